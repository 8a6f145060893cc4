<!-- Acrobot of task 4 (gym AcrobotEnv, "book" dynamics): two links of 1 kg and 1 m, centres of mass
     at 0.5 m, moments of inertia 1 kg m^2 about the centres, g = 9.8. q = (q1, q2): q1 = 0 hangs down,
     q2 relative to link 1; u = torque on the elbow (N m). Timestep 0.0125 s = dt / 4 (dt = 0.05 s). -->
<mujoco model="acrobot">
  <include file="scene.xml"/>
  <compiler angle="radian" inertiafromgeom="false" autolimits="false"/>
  <option timestep="0.0125" integrator="RK4" gravity="0 0 -9.8">
    <flag contact="disable" energy="enable"/>
  </option>
  <worldbody>
    <light name="key" pos="1 -5 4" dir="-0.3 1 -1" directional="true" castshadow="false"/>
    <geom name="floor" type="plane" pos="0 0 -2.3" size="6 4 0.1" material="floor"/>
    <camera name="front" pos="0 -5.8 0" xyaxes="1 0 0 0 0 1" fovy="45"/>
    <geom name="pivot" type="cylinder" fromto="0 -0.06 0 0 0.06 0" size="0.05" material="pivot"/>
    <body name="link1">
      <joint name="shoulder" type="hinge" axis="0 1 0"/>
      <inertial pos="0 0 -0.5" mass="1" diaginertia="1 1 1"/>
      <geom name="link1" type="capsule" fromto="0 0 0 0 0 -1" size="0.045" material="link"/>
      <body name="link2" pos="0 0 -1">
        <joint name="elbow" type="hinge" axis="0 1 0"/>
        <inertial pos="0 0 -0.5" mass="1" diaginertia="1 1 1"/>
        <geom name="elbow" type="cylinder" fromto="0 -0.08 0 0 0.08 0" size="0.05" material="pivot"/>
        <geom name="link2" type="capsule" fromto="0 -0.07 0 0 -0.07 -1" size="0.04" material="link2"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="elbow" joint="elbow"/>
  </actuator>
</mujoco>
