<!--
  The single-legged hopper of Hoseinifard & Sadedel (Sci. Rep. 2024), rebuilt in MJCF.

  Masses: robot.md's starting set (1.0 kg body, 0.2 kg arms, 0.01 kg toe, 700 N/m spring) scaled by 12
  in every mass, armature, stiffness and damping, geometry and time constants unchanged: the same hop
  with 12x the forces, so that a 25 N x 0.1 s push is the kick the paper's robot survived (README,
  "The robot"). hopper_mjx/config.py RobotConfig overrides the named masses, spring and damping.

  Units: m, kg, s, rad (angles in this file are in degrees only where MuJoCo reads degrees: the
  compiler is set to radians, so every angle here is in rad).

  Tree (world z up, x forward):
    torso (free)          12 kg, 0.10 m cube, carries both arms and the top vertex T of the rhombus
      arm1                hinge about y, rod along x, counterweights at both ends (x-z plane)
      arm2                hinge about x, rod along y, counterweights at both ends (y-z plane)
      link1  (fourlink)   actuated hinge at T; qpos is the half-angle alpha of the rhombus
        link3             hinge at the side vertex E1
          shank           hinge at the bottom vertex B, carries the spring
            foot (spring) passive linear spring along the leg; qpos is the deformation d (< 0 compressed)
              toe         sphere, the only geom that touches the ground
      link2, link4        the mirror half of the rhombus
    ground (mocap)        plane whose pose each lane moves and tilts mid-episode

  How the four-link loop is closed: four linear `joint` equalities (one row each) tie every rhombus
  hinge to alpha: link3 = -2 dalpha, shank = +dalpha, link2 = -dalpha, link4 = +2 dalpha. This is the
  exact kinematics of a rhombus whose top and bottom vertices both stay on the leg axis (the only
  way equal links can close with T and B on the axis), so B is always 2 l cos(alpha) below T and the
  end of link4 meets B. Compared with two `connect` equalities (6 rows, two of them redundant in the
  plane, 3D rows badly conditioned by the light links), these rows are linear and independent, which is
  what lets MJX's CG solver converge in a few iterations (see benchmarks/physics.py and README).

  Solver options: jacobian="sparse" + solver="CG". MJX's dense + Newton path calls LAPACK's batched
  Cholesky, which deadlocks on this 2-core CPU at >= 1024-2048 lanes (shared/design/platform.md);
  the sparse factorization and CG are plain JAX and do not.
-->
<mujoco model="hopper">
  <compiler angle="radian" autolimits="true" inertiafromgeom="true"/>
  <option timestep="0.002" gravity="0 0 -9.81" integrator="Euler" jacobian="sparse" solver="CG"
          iterations="8" ls_iterations="6" tolerance="1e-8" cone="pyramidal">
    <flag energy="disable"/>
  </option>

  <default>
    <!-- Only the toe collides: every other robot geom has contype = conaffinity = 0. -->
    <geom contype="0" conaffinity="0" density="0" solref="0.004 1" rgba="0.6 0.6 0.7 1"/>
    <joint damping="0.12" armature="0.0024" solreflimit="0.004 1"/>
    <equality solref="0.004 1"/>
    <default class="rhombus">
      <joint type="hinge" axis="0 -1 0" damping="0.12" armature="0.024"/>
      <geom type="capsule" size="0.006" mass="0.6" rgba="0.85 0.55 0.2 1"/>
    </default>
    <default class="arm">
      <joint type="hinge" range="-1.5707963 1.5707963" damping="0.12"/>
      <motor ctrlrange="-1 1" ctrllimited="true"/>
    </default>
  </default>

  <worldbody>
    <light name="sun" pos="0 0 3" dir="0 0 -1" directional="true"/>
    <camera name="side" pos="0 -2.2 0.5" xyaxes="1 0 0 0 0.2 1" mode="trackcom"/>

    <body name="ground" mocap="true" pos="0 0 0">
      <geom name="ground" type="plane" size="0 0 0.05" contype="1" conaffinity="1"
            friction="0.8 0.005 0.0001" solref="0.004 1" rgba="0.35 0.4 0.35 1"/>
    </body>

    <body name="torso" pos="0 0 0.31">
      <freejoint name="root"/>
      <!-- A 0.10 m cube: robot.md's 0.10 x 0.10 cross-section, no longer 0.20 m in x. The long box pitched more
           slowly than it rolled (I_yy 0.050 vs I_xx 0.020 kg*m^2) under the same 1 N*m arm reaction, and 32 N
           pushes along +-x were where the baseline fell (README, "The robot"). -->
      <geom name="torso" type="box" size="0.05 0.05 0.05" mass="12.0" rgba="0.3 0.45 0.7 1"/>
      <site name="torso" pos="0 0 0" size="0.01"/>
      <!-- upper leg segment from the torso to the top vertex T of the rhombus (part of the torso) -->
      <geom name="upper_leg" type="capsule" fromto="0 0 -0.05 0 0 -0.07" size="0.006" mass="0.0"/>

      <body name="arm1" pos="0 0 0.07">
        <joint name="arm1" class="arm" axis="0 1 0"/>
        <geom name="arm1_rod" type="capsule" fromto="-0.15 0 0 0.15 0 0" size="0.006" mass="0.48"/>
        <geom name="arm1_weight_pos" type="sphere" pos="0.15 0 0" size="0.02" mass="0.96" rgba="0.8 0.2 0.2 1"/>
        <geom name="arm1_weight_neg" type="sphere" pos="-0.15 0 0" size="0.02" mass="0.96" rgba="0.8 0.2 0.2 1"/>
        <site name="arm1" pos="0 0 0" size="0.01"/>
      </body>

      <body name="arm2" pos="0 0 0.10">
        <joint name="arm2" class="arm" axis="1 0 0"/>
        <geom name="arm2_rod" type="capsule" fromto="0 -0.15 0 0 0.15 0" size="0.006" mass="0.48"/>
        <geom name="arm2_weight_pos" type="sphere" pos="0 0.15 0" size="0.02" mass="0.96" rgba="0.2 0.7 0.2 1"/>
        <geom name="arm2_weight_neg" type="sphere" pos="0 -0.15 0" size="0.02" mass="0.96" rgba="0.2 0.7 0.2 1"/>
        <site name="arm2" pos="0 0 0" size="0.01"/>
      </body>

      <!-- Rhombus, link length l = 0.06 m, drawn at alpha0 = pi/4: side vertices at (+-l sin a0, -l cos a0). -->
      <body name="link1" pos="0 0 -0.07" childclass="rhombus">
        <joint name="fourlink" ref="0.7853982" range="0.4363323 1.1344640" stiffness="720"
               springref="0.7853982" damping="0.6"/>
        <geom name="link1" fromto="0 0 0 0.0424264 0 -0.0424264"/>
        <body name="link3" pos="0.0424264 0 -0.0424264">
          <joint name="link3"/>
          <geom name="link3" fromto="0 0 0 -0.0424264 0 -0.0424264"/>
          <site name="rhombus_bottom" pos="-0.0424264 0 -0.0424264" size="0.005"/>
          <body name="shank" pos="-0.0424264 0 -0.0424264">
            <joint name="shank"/>
            <geom name="shank" type="capsule" fromto="0 0 0 0 0 -0.04" size="0.007" mass="0.24"/>
            <site name="leg" pos="0 0 0" size="0.005"/>
            <body name="foot" pos="0 0 -0.04">
              <joint name="spring" type="slide" axis="0 0 -1" range="-0.13 0.005" stiffness="8400"
                     springref="0" damping="9.6" armature="0"/>
              <geom name="foot_rod" type="capsule" fromto="0 0 0.03 0 0 -0.075" size="0.005" mass="0.0"/>
              <geom name="toe" type="sphere" pos="0 0 -0.09" size="0.015" mass="0.12"
                    contype="1" conaffinity="1" friction="0.8 0.005 0.0001" rgba="0.1 0.1 0.1 1"/>
              <site name="toe" pos="0 0 -0.09" size="0.0155" type="sphere"/>
            </body>
          </body>
        </body>
      </body>
      <body name="link2" pos="0 0 -0.07" childclass="rhombus">
        <joint name="link2"/>
        <geom name="link2" fromto="0 0 0 -0.0424264 0 -0.0424264"/>
        <body name="link4" pos="-0.0424264 0 -0.0424264">
          <joint name="link4"/>
          <geom name="link4" fromto="0 0 0 0.0424264 0 -0.0424264"/>
          <site name="link4_end" pos="0.0424264 0 -0.0424264" size="0.005"/>
        </body>
      </body>
    </body>
  </worldbody>

  <equality>
    <!-- y - y0 = a0 + a1 (x - x0): each rhombus hinge follows alpha (x = fourlink) exactly. -->
    <joint name="close_link3" joint1="link3" joint2="fourlink" polycoef="0 -2 0 0 0"/>
    <joint name="close_shank" joint1="shank" joint2="fourlink" polycoef="0 1 0 0 0"/>
    <joint name="close_link2" joint1="link2" joint2="fourlink" polycoef="0 -1 0 0 0"/>
    <joint name="close_link4" joint1="link4" joint2="fourlink" polycoef="0 2 0 0 0"/>
  </equality>

  <actuator>
    <!-- The controllers saturate T1 at controller.fourlink_torque_limit (72 N*m); this range is only a guard. -->
    <motor name="fourlink" joint="fourlink" ctrlrange="-200 200" ctrllimited="true"/>
    <motor name="arm1" joint="arm1" class="arm"/>
    <motor name="arm2" joint="arm2" class="arm"/>
  </actuator>

  <sensor>
    <!-- Table 1 signals that are not joint qpos/qvel; orientations come from the named sites' frames. -->
    <touch name="toe_touch" site="toe"/>
    <framelinvel name="torso_linvel" objtype="site" objname="torso"/>
    <frameangvel name="torso_angvel" objtype="site" objname="torso"/>
    <framelinvel name="toe_linvel" objtype="site" objname="toe"/>
    <framepos name="toe_pos" objtype="site" objname="toe"/>
    <frameangvel name="leg_angvel" objtype="site" objname="leg"/>
    <!-- Frame signals as sensors too, so every backend (MJX, or MuJoCo's C engine via mujoco.batch) hands back
         all the controllers read in sensordata and qpos/qvel. -->
    <framepos name="torso_pos" objtype="xbody" objname="torso"/>
    <framezaxis name="leg_zaxis" objtype="site" objname="leg"/>
    <framexaxis name="arm1_xaxis" objtype="site" objname="arm1"/>
    <frameyaxis name="arm2_yaxis" objtype="site" objname="arm2"/>
  </sensor>
</mujoco>
