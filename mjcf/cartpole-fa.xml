<!-- Fully-actuated cartpole (task 5): cartpole.xml unchanged, plus a torque on the pole hinge.
     u[0] = force on the cart (N), u[1] = hinge torque (N m). -->
<mujoco model="cartpole-fa">
  <include file="cartpole.xml"/>
  <actuator>
    <motor name="hinge_torque" joint="hinge"/>
  </actuator>
</mujoco>
