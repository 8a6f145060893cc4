<!-- Fully-actuated acrobot (task 6): acrobot.xml unchanged, plus a torque on the shoulder.
     u[0] = elbow torque, u[1] = shoulder torque (N m). -->
<mujoco model="acrobot-fa">
  <include file="acrobot.xml"/>
  <actuator>
    <motor name="shoulder" joint="shoulder"/>
  </actuator>
</mujoco>
