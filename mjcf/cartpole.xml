<!-- Cartpole of task 3 (the authors' modified gym CartPole, Barto-Sutton equations):
     cart 0.5 kg on a frictionless rail, pole a uniform rod of 0.5 kg and length 1 m (half-length 0.5)
     on a frictionless hinge, g = 9.8. q = (x, phi): phi = 0 upright, phi > 0 leans toward +x.
     u = horizontal force on the cart (N). Timestep 0.005 s = dt / 4 (dt = 0.02 s). -->
<mujoco model="cartpole">
  <include file="scene.xml"/>
  <compiler angle="radian" inertiafromgeom="false" autolimits="false"/>
  <option timestep="0.005" integrator="RK4" gravity="0 0 -9.8">
    <flag contact="disable" energy="enable"/>
  </option>
  <worldbody>
    <light name="key" pos="1 -4 3" dir="-0.3 1 -1" directional="true" castshadow="false"/>
    <geom name="floor" type="plane" pos="0 0 -1.2" size="8 4 0.1" material="floor"/>
    <camera name="front" pos="0 -4.2 0.3" xyaxes="1 0 0 0 0 1" fovy="45"/>
    <camera name="track" mode="trackcom" pos="0 -4.2 0.3" xyaxes="1 0 0 0 0 1" fovy="45"/>
    <geom name="rail" type="box" pos="0 0.06 0" size="6 0.01 0.015" material="rail"/>
    <body name="cart">
      <joint name="slider" type="slide" axis="1 0 0"/>
      <!-- only the mass matters for a slide joint; the rotational inertia is never used -->
      <inertial pos="0 0 0" mass="0.5" diaginertia="0.01 0.01 0.01"/>
      <geom name="cart" type="box" size="0.2 0.05 0.08" material="cart"/>
      <body name="pole">
        <joint name="hinge" type="hinge" axis="0 1 0"/>
        <!-- uniform rod of length 1: centre of mass 0.5 m up, inertia m L^2 / 12 = 1/24 about it -->
        <inertial pos="0 0 0.5" mass="0.5" diaginertia="0.041666666666666664 0.041666666666666664 1e-6"/>
        <geom name="pole" type="capsule" fromto="0 -0.07 0 0 -0.07 1" size="0.035" material="link"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="force" joint="slider"/>
  </actuator>
</mujoco>
