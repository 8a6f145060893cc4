<!-- Shared look of every symoden-bench model: sky, floor texture, materials, off-screen buffer.
     Visual only: nothing here has mass or collides. Shadows are off (shadowsize="0"): with them
     CPU (llvmpipe) rendering is about 30x slower. -->
<mujoco>
  <visual>
    <global offwidth="1280" offheight="720"/>
    <quality shadowsize="0"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0.1 0.1 0.1"/>
  </visual>
  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.42 0.55 0.70" rgb2="0.05 0.07 0.10"
             width="256" height="256"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.20 0.24 0.28" rgb2="0.16 0.19 0.22"
             width="256" height="256" mark="edge" markrgb="0.3 0.34 0.38"/>
    <material name="floor" texture="grid" texrepeat="8 8" reflectance="0"/>
    <material name="link" rgba="0.85 0.45 0.15 1"/>
    <material name="link2" rgba="0.20 0.55 0.85 1"/>
    <material name="cart" rgba="0.55 0.60 0.65 1"/>
    <material name="rail" rgba="0.35 0.35 0.38 1"/>
    <material name="pivot" rgba="0.9 0.9 0.9 1"/>
  </asset>
  <default>
    <!-- No contacts, no passive forces: the dynamics are exactly the analytic ones. -->
    <geom contype="0" conaffinity="0"/>
    <joint damping="0" armature="0" frictionloss="0" stiffness="0" limited="false"/>
    <motor ctrllimited="false" gear="1"/>
  </default>
</mujoco>
