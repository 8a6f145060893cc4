<!-- Pendulum of tasks 1 and 2: a uniform rod, m = 1 kg, length 1 m, about a frictionless pivot.
     q = 0 hangs down; q'' = -15 sin q + 3 u (u the pivot torque, N m).
     Timestep 0.0125 s = dt / 4 of the tasks (dt = 0.05 s): each sample is four RK4 steps. -->
<mujoco model="pendulum">
  <include file="scene.xml"/>
  <compiler angle="radian" inertiafromgeom="false" autolimits="false"/>
  <option timestep="0.0125" integrator="RK4" gravity="0 0 -10">
    <flag contact="disable" energy="enable"/>
  </option>
  <worldbody>
    <light name="key" pos="1 -3 3" dir="-0.3 1 -1" directional="true" castshadow="false"/>
    <geom name="floor" type="plane" pos="0 0 -1.3" size="4 4 0.1" material="floor"/>
    <camera name="front" pos="0 -3.0 0" xyaxes="1 0 0 0 0 1" fovy="45"/>
    <geom name="pivot" type="cylinder" fromto="0 -0.06 0 0 0.06 0" size="0.05" material="pivot"/>
    <body name="pole">
      <joint name="hinge" type="hinge" axis="0 1 0"/>
      <!-- uniform rod: centre of mass at 0.5 m, inertia m L^2 / 12 = 1/12 about its centre -->
      <inertial pos="0 0 -0.5" mass="1" diaginertia="0.08333333333333333 0.08333333333333333 1e-6"/>
      <geom name="pole" type="capsule" fromto="0 0 0 0 0 -1" size="0.045" material="link"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="torque" joint="hinge"/>
  </actuator>
</mujoco>
