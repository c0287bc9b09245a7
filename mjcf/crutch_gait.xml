<!--
  crutchgait: the 5-DOF sagittal swing-through crutch-gait model (docs/model.md).

  This file is the single source of truth: the body (segments, masses, inertias,
  lengths) and every force-law parameter (plugin config) live here.  The CasADi
  optimizer reads them from the compiled model; nothing is typed in twice.

  Generalized coordinates, qpos = z:
    root_x  (m)   hip horizontal position, forward +
    root_z  (m)   hip height above the ground (ground at 0)
    trunk   (rad) trunk angle from vertical, + leans backward
    hip     (rad) legs relative to trunk, + flexion (legs forward)
    shoulder(rad) arms relative to trunk, + flexion (arms forward)
  Hinge axes are (0 -1 0): counter-clockwise positive seen with x forward to the
  right and z up.  Reference body: 75 kg, 1.80 m (Winter's tables), 0.6 kg per
  crutch and 2.0 kg per KAFO.

  Actuators (order = docs/model.md sec. 1): iliopsoas, glutei, hamstrings,
  rectus_femoris (crutchgait.muscle; gear = hip moment arm, m, + flexes),
  shoulder_flexors, shoulder_extensors (crutchgait.shoulder).  Each has
  ctrlrange 0..1 (neural excitation) and one activation state: ctrl[:6].
  After them come four friction helpers (ctrl[6:10]; not controls): the
  contact plugin writes their ctrl in every step so that MuJoCo's implicit
  integrator sees the friction's slope; they add no force.

  MuJoCo's own collisions are off (contype/conaffinity 0); the ground forces
  come from the crutchgait.contact plugin at the sites `foot` and `crutch_tip`.
  crutchenv.load_model(contact="native") switches to MuJoCo contacts instead.
-->
<mujoco model="crutch_gait">
  <compiler angle="radian" autolimits="true"/>
  <!-- implicitfast at 1 ms.  The contact friction tanh(v/(2 v0)), v0 = 0.01 m/s, is a
       stiff viscous mode (eigenvalues to about -6e4 /s at a loaded crutch tip) that explicit
       integrators resolve only at steps of 0.05 ms or less; implicitfast integrates it
       implicitly through the friction helper actuators below (the contact plugin hands
       them the friction's slope), and every other force explicitly.  Faithfulness against
       0.01 ms Euler: README "Physics step".  For the former explicit step:
       timestep="0.00005" integrator="Euler" (crutchenv.env.ACCURATE_PHYSICS).
       MuJoCo's collision detection is disabled: no geom collides (contype 0), so it finds
       nothing and costs 0.35 us of a 3.3 us step; contact="native" enables it again. -->
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>

  <extension>
    <plugin plugin="crutchgait.muscle"/>
    <plugin plugin="crutchgait.shoulder"/>
    <plugin plugin="crutchgait.contact">
      <instance name="ground_contact">
        <!-- k: 4 published points (heel+toe, both feet) = 2e8; 2 crutches = 1e8 (N/m^3) -->
        <config key="sites" value="foot crutch_tip"/>
        <config key="stiffness" value="2.0e8 1.0e8"/>
        <config key="damping" value="0.85 0.85"/>
        <config key="friction" value="1.0 1.0"/>
        <config key="v0" value="0.01 0.01"/>
        <config key="offground_stiffness" value="1.0 1.0"/>
        <config key="ground_x" value=""/>
        <config key="ground_z" value="0"/>
        <!-- implicit friction: (derivative actuator, compensating motor) per site, see the
             actuators below; empty = friction integrated explicitly -->
        <config key="friction_actuators"
                value="friction_dv_foot friction_comp_foot friction_dv_crutch_tip friction_comp_crutch_tip"/>
      </instance>
    </plugin>
    <plugin plugin="crutchgait.joint_passive">
      <instance name="joint_passive">
        <config key="joints" value="hip shoulder"/>
        <config key="k1" value="1 1"/>
        <config key="b" value="1 1"/>
        <config key="k2" value="10000 10000"/>
        <config key="qmin_deg" value="-30 -60"/>
        <config key="qmax_deg" value="160 120"/>
      </instance>
    </plugin>
  </extension>

  <visual>
    <quality shadowsize="1024"/>
    <global offwidth="1920" offheight="1080"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.5 0.5 0.5"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.84 0.86" rgb2="0.72 0.74 0.77"
             width="200" height="200" mark="edge" markrgb="0.3 0.3 0.3"/>
    <material name="ground" texture="grid" texrepeat="1 1" texuniform="true"/>
    <material name="body" rgba="0.20 0.35 0.60 1"/>
    <material name="legs" rgba="0.25 0.55 0.35 1"/>
    <material name="arms" rgba="0.85 0.55 0.20 1"/>
    <material name="crutch" rgba="0.35 0.35 0.35 1"/>
  </asset>

  <default>
    <geom contype="0" conaffinity="0" condim="3" friction="1 0.005 0.0001"/>
    <joint armature="0" damping="0" frictionloss="0"/>
  </default>

  <worldbody>
    <light name="sun" pos="0 -3 5" dir="0 0.5 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="ground"/>
    <!-- the world frame of the friction helper actuators (refsite) -->
    <site name="ground_frame" pos="0 0 0" size="0.005" group="5"/>

    <!-- The trunk body's origin is the hip joint.  qpos0 = quiet standing height. -->
    <body name="trunk" pos="0 0 0.94">
      <joint name="root_x" type="slide" axis="1 0 0"/>
      <joint name="root_z" type="slide" axis="0 0 1" ref="0.94"/>
      <joint name="trunk" type="hinge" axis="0 -1 0"/>
      <inertial pos="0 0 0.333" mass="43.35" diaginertia="2.786 2.786 2.786"/>
      <geom name="trunk" type="capsule" fromto="0 0 0 0 0 0.504" size="0.05" material="body"/>
      <geom name="head" type="sphere" pos="0 0 0.62" size="0.09" material="body"/>
      <site name="hip" pos="0 0 0" size="0.02"/>
      <site name="shoulder" pos="0 0 0.504" size="0.02"/>
      <camera name="side" mode="trackcom" pos="0 -4.0 0.0" xyaxes="1 0 0 0 0 1" fovy="40"/>

      <body name="legs" pos="0 0 0">
        <joint name="hip" type="hinge" axis="0 -1 0"/>
        <inertial pos="0 0 -0.404" mass="28.15" diaginertia="2.403 2.403 2.403"/>
        <geom name="legs" type="capsule" fromto="0 0 0 0 0 -0.934" size="0.04" material="legs"/>
        <geom name="foot_geom" type="sphere" pos="0 0 -0.944" size="0.01" material="legs"/>
        <site name="foot" pos="0 0 -0.954" size="0.015"/>
      </body>

      <body name="arms" pos="0 0 0.504">
        <joint name="shoulder" type="hinge" axis="0 -1 0"/>
        <inertial pos="0 0 -0.407" mass="8.70" diaginertia="0.901 0.901 0.901"/>
        <geom name="arms" type="capsule" fromto="0 0 0 0 0 -0.62" size="0.03" material="arms"/>
        <geom name="crutch" type="capsule" fromto="0 0 -0.25 0 0 -1.40" size="0.012"
              material="crutch"/>
        <geom name="tip_geom" type="sphere" pos="0 0 -1.41" size="0.01" material="crutch"/>
        <site name="crutch_tip" pos="0 0 -1.42" size="0.015"/>
      </body>

      <plugin instance="ground_contact"/>
      <plugin instance="joint_passive"/>
    </body>
  </worldbody>

  <actuator>
    <!-- Hill muscles: gear = hip moment arm (m).  Vmax in Lceopt/s, kpee in Fmax/Lceopt^2,
         damping in Fmax per Lceopt/s; strength scales the active force (SCI). -->
    <plugin name="iliopsoas" joint="hip" plugin="crutchgait.muscle" actdim="1" gear="0.050"
            ctrlrange="0 1">
      <config key="fmax" value="1500"/> <config key="lceopt" value="0.102"/>
      <config key="width" value="1.298"/> <config key="peeslack" value="1.2"/>
      <config key="seeslack" value="0.142"/> <config key="l0" value="0.248"/>
      <config key="vmax" value="10"/> <config key="arel" value="0.25"/>
      <config key="gmax" value="1.8"/> <config key="kpee" value="1.0"/>
      <config key="damping" value="0.001"/> <config key="strength" value="1"/>
      <config key="tact" value="0.010"/> <config key="tdeact" value="0.040"/>
    </plugin>
    <plugin name="glutei" joint="hip" plugin="crutchgait.muscle" actdim="1" gear="-0.062"
            ctrlrange="0 1">
      <config key="fmax" value="3000"/> <config key="lceopt" value="0.200"/>
      <config key="width" value="0.625"/> <config key="peeslack" value="1.2"/>
      <config key="seeslack" value="0.157"/> <config key="l0" value="0.271"/>
      <config key="vmax" value="10"/> <config key="arel" value="0.25"/>
      <config key="gmax" value="1.8"/> <config key="kpee" value="1.0"/>
      <config key="damping" value="0.001"/> <config key="strength" value="1"/>
      <config key="tact" value="0.010"/> <config key="tdeact" value="0.040"/>
    </plugin>
    <plugin name="hamstrings" joint="hip" plugin="crutchgait.muscle" actdim="1" gear="-0.072"
            ctrlrange="0 1">
      <config key="fmax" value="3000"/> <config key="lceopt" value="0.104"/>
      <config key="width" value="1.197"/> <config key="peeslack" value="1.2"/>
      <config key="seeslack" value="0.334"/> <config key="l0" value="0.383"/>
      <config key="vmax" value="10"/> <config key="arel" value="0.25"/>
      <config key="gmax" value="1.8"/> <config key="kpee" value="1.0"/>
      <config key="damping" value="0.001"/> <config key="strength" value="1"/>
      <config key="tact" value="0.010"/> <config key="tdeact" value="0.040"/>
    </plugin>
    <plugin name="rectus_femoris" joint="hip" plugin="crutchgait.muscle" actdim="1" gear="0.034"
            ctrlrange="0 1">
      <config key="fmax" value="1200"/> <config key="lceopt" value="0.081"/>
      <config key="width" value="1.443"/> <config key="peeslack" value="1.4"/>
      <config key="seeslack" value="0.398"/> <config key="l0" value="0.474"/>
      <config key="vmax" value="10"/> <config key="arel" value="0.25"/>
      <config key="gmax" value="1.8"/> <config key="kpee" value="1.0"/>
      <config key="damping" value="0.001"/> <config key="strength" value="1"/>
      <config key="tact" value="0.010"/> <config key="tdeact" value="0.040"/>
    </plugin>
    <!-- Shoulder torque surfaces fitted to DAS3 (angle deg, velocity deg/s), docs/model.md sec. 5.
         coef order: p00 p10 p01 p20 p11 p02 p21 p12 p03. -->
    <plugin name="shoulder_flexors" joint="shoulder" plugin="crutchgait.shoulder" actdim="1"
            gear="1" ctrlrange="0 1">
      <config key="coef" value="9.12584e+01 5.57984e-01 -9.53369e-02 -7.31144e-03 -8.62739e-04 -8.28730e-06 9.72236e-06 -1.30303e-07 5.49080e-08"/>
      <config key="angle_range_deg" value="-60 120"/> <config key="velocity_max_deg" value="500"/>
      <config key="smooth_angle_deg" value="1"/> <config key="smooth_velocity_deg" value="5"/>
      <config key="smooth_torque" value="1"/> <config key="sign" value="1"/>
      <config key="strength" value="1"/>
      <config key="tact" value="0.010"/> <config key="tdeact" value="0.040"/>
    </plugin>
    <plugin name="shoulder_extensors" joint="shoulder" plugin="crutchgait.shoulder" actdim="1"
            gear="1" ctrlrange="0 1">
      <config key="coef" value="-1.02188e+02 -2.86101e-01 -1.28396e-01 8.79501e-03 1.09402e-04 1.40830e-05 9.16030e-06 9.481595e-09 7.315675e-08"/>
      <config key="angle_range_deg" value="-60 120"/> <config key="velocity_max_deg" value="500"/>
      <config key="smooth_angle_deg" value="1"/> <config key="smooth_velocity_deg" value="5"/>
      <config key="smooth_torque" value="1"/> <config key="sign" value="-1"/>
      <config key="strength" value="1"/>
      <config key="tact" value="0.010"/> <config key="tdeact" value="0.040"/>
    </plugin>

    <!-- Friction helpers (not controls: the contact plugin writes their ctrl in every
         evaluation).  Per contact site, along world x: friction_dv_* has force
         ctrl * vx with ctrl = dFx/dvx (<= 0), friction_comp_* the force -ctrl_dv * vx, so
         the pair adds no force, but implicitfast integrates the friction's velocity
         derivative implicitly.  They come after the six excitations: ctrl[:6]. -->
    <general name="friction_dv_foot" site="foot" refsite="ground_frame" gear="1 0 0 0 0 0"
             gaintype="affine" gainprm="0 0 1" biastype="none" group="5"/>
    <motor name="friction_comp_foot" site="foot" refsite="ground_frame" gear="1 0 0 0 0 0"
           group="5"/>
    <general name="friction_dv_crutch_tip" site="crutch_tip" refsite="ground_frame"
             gear="1 0 0 0 0 0" gaintype="affine" gainprm="0 0 1" biastype="none" group="5"/>
    <motor name="friction_comp_crutch_tip" site="crutch_tip" refsite="ground_frame"
           gear="1 0 0 0 0 0" group="5"/>
  </actuator>

  <keyframe>
    <!-- Crutch and feet on the ground: trunk leaning forward, legs vertical. -->
    <key name="stand" qpos="0 0.938 -0.4 0.4 0.45"/>
  </keyframe>
</mujoco>
