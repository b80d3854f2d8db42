<!--
  quadfl quadrotor: the vehicle of "Trajectory Tracking Control of a Quadrotor Using Feedback
  Linearization", Table 1 and eq. (1).

  Where every number comes from (src/quadfl/params.py is the one home; tests/test_model.py asserts
  that this file agrees with it):
    mass 2 kg, diaginertia 1.2416 1.2416 2.4832 kg m^2 ....... Table 1 (m, Ixx, Iyy, Izz), at the COM
    rotor sites at distance 0.20 m ............................ Table 1 (l); layout of eq. (1):
                                                                 1 at +x, 2 at -y, 3 at -x, 4 at +y
    actuator gear "0 0 1 0 0 -+0.01" .......................... thrust f_i along site z, reaction torque
                                                                 -c f_i (rotors 1, 3), +c f_i (2, 4), c = 0.01 m
    gravity 0 0 -9.81 ......................................... Table 1 (g), z up
    hover keyframe ctrl 4.905 N each = m g / 4 ................ u = m g

  Visual geoms are massless and collide with nothing; contacts are disabled, so the floor is only
  for depth in videos. Fluid forces are off (density = viscosity = 0), as in the paper's model.
-->
<mujoco model="quadfl_quadrotor">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>

  <option timestep="0.001" integrator="RK4" gravity="0 0 -9.81" density="0" viscosity="0">
    <flag contact="disable"/>
  </option>

  <visual>
    <global offwidth="1920" offheight="1080"/>
    <quality shadowsize="2048"/>
    <map znear="0.01" zfar="500"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.22 0.25 0.28" rgb2="0.30 0.33 0.36"
             width="512" height="512" mark="edge" markrgb="0.5 0.55 0.6"/>
    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true" reflectance="0.05"/>
    <material name="body" rgba="0.15 0.18 0.22 1"/>
    <material name="arm" rgba="0.35 0.38 0.42 1"/>
    <material name="rotor" rgba="0.75 0.78 0.82 0.55"/>
    <material name="nose" rgba="1.0 0.45 0.05 1"/>
  </asset>

  <default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1" mass="0" density="0"/>
    </default>
    <default class="rotor">
      <general ctrllimited="false"/>
    </default>
  </default>

  <worldbody>
    <light name="sun" pos="0 0 30" dir="0 0 -1" directional="true" diffuse="0.8 0.8 0.8"/>
    <geom name="floor" class="visual" type="plane" size="0 0 0.05" material="grid"/>
    <camera name="wide" pos="-14 -14 16" xyaxes="0.707 -0.707 0 0.43 0.43 0.79" fovy="55"/>

    <body name="quad" pos="0 0 1">
      <freejoint name="root"/>
      <inertial pos="0 0 0" mass="2" diaginertia="1.2416 1.2416 2.4832"/>
      <camera name="track" mode="trackcom" pos="-2.5 -2.5 1.6" xyaxes="0.707 -0.707 0 0.33 0.33 0.88"/>

      <geom name="hub" class="visual" type="box" size="0.06 0.06 0.025" material="body"/>
      <geom name="arm_x" class="visual" type="capsule" fromto="-0.2 0 0 0.2 0 0" size="0.012" material="arm"/>
      <geom name="arm_y" class="visual" type="capsule" fromto="0 -0.2 0 0 0.2 0" size="0.012" material="arm"/>
      <geom name="rotor1" class="visual" type="cylinder" pos="0.2 0 0.02" size="0.08 0.004" material="rotor"/>
      <geom name="rotor2" class="visual" type="cylinder" pos="0 -0.2 0.02" size="0.08 0.004" material="rotor"/>
      <geom name="rotor3" class="visual" type="cylinder" pos="-0.2 0 0.02" size="0.08 0.004" material="rotor"/>
      <geom name="rotor4" class="visual" type="cylinder" pos="0 0.2 0.02" size="0.08 0.004" material="rotor"/>
      <!-- heading marker: points along body +x -->
      <geom name="nose" class="visual" type="capsule" fromto="0.06 0 0.03 0.28 0 0.03" size="0.015" material="nose"/>

      <site name="thrust1" pos="0.2 0 0" size="0.01"/>
      <site name="thrust2" pos="0 -0.2 0" size="0.01"/>
      <site name="thrust3" pos="-0.2 0 0" size="0.01"/>
      <site name="thrust4" pos="0 0.2 0" size="0.01"/>
      <site name="imu" pos="0 0 0" size="0.01"/>
    </body>
  </worldbody>

  <actuator>
    <general name="rotor1" class="rotor" site="thrust1" gear="0 0 1 0 0 -0.01"/>
    <general name="rotor2" class="rotor" site="thrust2" gear="0 0 1 0 0 0.01"/>
    <general name="rotor3" class="rotor" site="thrust3" gear="0 0 1 0 0 -0.01"/>
    <general name="rotor4" class="rotor" site="thrust4" gear="0 0 1 0 0 0.01"/>
  </actuator>

  <sensor>
    <gyro name="body_gyro" site="imu"/>
    <accelerometer name="body_linacc" site="imu"/>
    <framequat name="body_quat" objtype="site" objname="imu"/>
  </sensor>

  <keyframe>
    <key name="hover" qpos="0 0 1 1 0 0 0" qvel="0 0 0 0 0 0" ctrl="4.905 4.905 4.905 4.905"/>
  </keyframe>
</mujoco>
