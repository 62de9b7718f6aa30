<!--
  ACT-like hand at the rotary dimmer of seed 001 (tasks 2-4): the index finger of finger.xml, unchanged,
  and a thumb with eight tendons, turning a dimmer knob on a vertical shaft under the fingertip.

  Frame as in finger.xml: the index MCP joint centre is 0.15 m above the world origin, the finger points
  along +x, its palmar side faces -z, gravity is -z. The thumb sits beside the index on the radial (+y)
  side and works in the plane of the palm: its CMC, MCP and IP joints flex about -z (a positive angle
  curls the tip toward the index, -y) and its CMC abducts about -y (a positive angle lifts the tip).
  Its tendons (flexors FPL, FPB; extensors EPL, EPB; abductors APL, APB; adductor ADP; opponens OPP) run
  between sheath sites like the finger's, so their moment arms change with posture; the passive springs
  are preloaded so that the start pose is the equilibrium at the 1.38 N floor tension in every tendon.

  The knob is a 44 mm rubber-gripped cylinder whose top face sits 1 mm under the index pad, its shaft
  14 mm to the ulnar (-y) side of the pad. Flexing drags the pad back (-x) across the top face, so the
  friction of a pad pressed down turns the knob (positive angle about +z, clockwise as the finger sees
  it) until the pad leaves the face at its back edge; the thumb's pad, 6 mm off the knob's +y rim at
  rest, curls it the same way. Only the two pads touch the knob (contact pairs). The knob's pot wiper
  and its detent-free friction are the joint's range (0-270 deg) and frictionloss: 10 mN m, the low
  end of a rotary dimmer's 10-30 mN m, held stiffly (no creep below it). At the 14 mm from the shaft
  where the index pad works that takes 0.7 N of drag, so the pad must press with at least 0.8 N
  (friction 0.9): several times what the demonstration played back presses with.
-->
<mujoco model="act_hand_knob">
  <compiler angle="radian" autolimits="true"/>
  <!-- The motor constants of the emulated tendon boards: the emulator's own, never the controller's. -->
  <custom>
    <numeric name="motor_torque_constant_nm_per_a" data="0.0276"/>
    <numeric name="spool_radius_m" data="0.005"/>
  </custom>

  <option timestep="0.0025" integrator="implicitfast" gravity="0 0 -9.81">
    <flag island="disable"/>
  </option>
  <size memory="2M"/>

  <default>
    <geom contype="0" conaffinity="0" rgba="0.85 0.8 0.7 1"/>
    <joint solreflimit="0.004 1" solimplimit="0.95 0.99 0.001"/>
    <site size="0.0012" rgba="0.2 0.2 0.9 1"/>
    <tendon width="0.0008" rgba="0.8 0.2 0.2 1"/>
    <default class="motor">
      <general dyntype="filter" dynprm="0.005" gaintype="fixed" gainprm="-1" biastype="none"
               ctrllimited="true" ctrlrange="0 12"/>
    </default>
  </default>

  <worldbody>
    <frame name="palm" pos="0 0 0.15">
      <geom name="palm" type="box" pos="-0.045 0 0" size="0.04 0.012 0.011"/>
      <!-- Tendon sheaths in the palm. -->
      <site name="FDP_palm" pos="-0.020 0 -0.010"/>
      <site name="FDS_palm" pos="-0.020 0 -0.012"/>
      <site name="EI_palm" pos="-0.004 0 0.009"/>
      <site name="RI_palm" pos="-0.001 0.0085 0.008"/>
      <site name="PI_palm" pos="-0.001 -0.0085 0.008"/>
      <site name="LUM_palm" pos="-0.018 0.002 -0.008"/>

      <body name="proximal">
        <joint name="MCP_abd" type="hinge" axis="0 0 1" range="-0.35 0.35"
               stiffness="0.1" springref="-0.0404" damping="0.008" armature="2e-5"/>
        <joint name="MCP_flex" type="hinge" axis="0 1 0" range="-0.35 1.57"
               stiffness="0.06" springref="-0.2783" damping="0.008" armature="2e-5"/>
        <geom name="proximal" type="capsule" fromto="0 0 0 0.045 0 0" size="0.0085" mass="0.020"/>
        <site name="FDP_p1" pos="0.010 0 -0.009"/>
        <site name="FDP_p2" pos="0.034 0 -0.0068"/>
        <site name="FDS_p1" pos="0.010 0 -0.0105"/>
        <site name="FDS_p2" pos="0.034 0 -0.0075"/>
        <site name="EI_p1" pos="0.006 0 0.0085"/>
        <site name="EI_p2" pos="0.043 0 0.0045"/>
        <!-- Interossei: dorsal-lateral over the MCP, inserting on the proximal phalanx. -->
        <site name="RI_p1" pos="0.010 0.0065 0.0075"/>
        <site name="PI_p1" pos="0.010 -0.0065 0.0075"/>
        <!-- Lumbrical: palmar of the MCP axis (flexor there), then into the dorsal hood. -->
        <site name="LUM_p1" pos="0.012 0.0035 -0.006"/>
        <site name="LUM_p2" pos="0.043 0.002 0.0045"/>

        <body name="middle" pos="0.045 0 0">
          <joint name="PIP" type="hinge" axis="0 1 0" range="0 1.83"
                 stiffness="0.03" springref="-0.2162" damping="0.003" armature="1e-5"/>
          <geom name="middle" type="capsule" fromto="0 0 0 0.025 0 0" size="0.0075" mass="0.012"/>
          <site name="FDP_m1" pos="0.009 0 -0.006"/>
          <site name="FDP_m2" pos="0.019 0 -0.005"/>
          <site name="FDS_m1" pos="0.010 0 -0.0065"/>
          <site name="EI_m1" pos="0.002 0 0.0045"/>
          <site name="EI_m2" pos="0.023 0 0.0045"/>
          <site name="LUM_m1" pos="0.002 0.001 0.0045"/>
          <site name="LUM_m2" pos="0.023 0.001 0.0045"/>

          <body name="distal" pos="0.025 0 0">
            <joint name="DIP" type="hinge" axis="0 1 0" range="0 1.48"
                   stiffness="0.015" springref="0.4034" damping="0.0012" armature="5e-6"/>
            <geom name="distal" type="capsule" fromto="0 0 0 0.016 0 0" size="0.0065" mass="0.006"/>
            <!-- Silicone skin on the palmar fingertip: the only finger geom that collides. -->
            <geom name="pad" type="sphere" pos="0.014 0 -0.0015" size="0.0075" mass="0.002"
                  rgba="0.9 0.6 0.6 1"/>
            <site name="FDP_d1" pos="0.006 0 -0.004"/>
            <site name="EI_d1" pos="0.002 0 0.004"/>
            <site name="LUM_d1" pos="0.002 0.001 0.004"/>
          </body>
        </body>
      </body>
    </frame>


    <!-- The thumb: CMC abduction about -y (a positive angle lifts the tip), CMC, MCP and IP flexion about -z
         (a positive angle curls the tip toward the index, -y). Its frame: +x along the thumb, -y the
         palmar (flexor) side, +z the abductor side. -->
    <frame name="thumb_base" pos="-0.006 0.0335 0.1105">
      <site name="FPL_base" pos="-0.016 -0.011 0"/>
      <site name="FPB_base" pos="-0.004 -0.012 0"/>
      <site name="EPL_base" pos="-0.016 0.011 0"/>
      <site name="EPB_base" pos="-0.004 0.012 0"/>
      <site name="APL_base" pos="-0.010 0.003 0.012"/>
      <site name="APB_base" pos="-0.006 -0.006 0.011"/>
      <site name="ADP_base" pos="-0.008 -0.002 -0.013"/>
      <site name="OPP_base" pos="-0.006 -0.011 -0.008"/>
      <body name="thumb_metacarpal">
        <joint name="CMC_abd" type="hinge" axis="0 -1 0" range="-0.5 0.5"
               stiffness="0.12" springref="0.1484" damping="0.01" armature="3e-5"/>
        <joint name="CMC_flex" type="hinge" axis="0 0 -1" range="-0.6 0.8"
               stiffness="0.12" springref="-0.1443" damping="0.01" armature="3e-5"/>
        <geom name="thumb_metacarpal" type="capsule" fromto="0 0 0 0.042 0 0" size="0.0095" mass="0.025"/>
        <site name="FPL_m1" pos="0.012 -0.0105 0"/>
        <site name="FPL_m2" pos="0.036 -0.0095 0"/>
        <site name="FPB_m1" pos="0.012 -0.0115 0"/>
        <site name="FPB_m2" pos="0.038 -0.0095 0"/>
        <site name="EPL_m1" pos="0.012 0.0105 0"/>
        <site name="EPL_m2" pos="0.036 0.0095 0"/>
        <site name="EPB_m1" pos="0.012 0.0110 0"/>
        <site name="EPB_m2" pos="0.038 0.0095 0"/>
        <site name="APL_m1" pos="0.008 0.003 0.0100"/>
        <site name="APB_m1" pos="0.014 -0.004 0.0095"/>
        <site name="APB_m2" pos="0.038 -0.004 0.0085"/>
        <site name="ADP_m1" pos="0.020 -0.002 -0.0100"/>
        <site name="ADP_m2" pos="0.038 -0.002 -0.0085"/>
        <site name="OPP_m1" pos="0.026 -0.0080 -0.0070"/>
        <body name="thumb_proximal" pos="0.042 0 0">
          <joint name="TMCP" type="hinge" axis="0 0 -1" range="-0.3 1.0"
                 stiffness="0.05" springref="-0.1159" damping="0.004" armature="1e-5"/>
          <geom name="thumb_proximal" type="capsule" fromto="0 0 0 0.030 0 0" size="0.0085" mass="0.012"/>
          <site name="FPL_p1" pos="0.008 -0.0085 0"/>
          <site name="FPL_p2" pos="0.024 -0.0080 0"/>
          <site name="FPB_p1" pos="0.008 -0.0090 0"/>
          <site name="EPL_p1" pos="0.004 0.0085 0"/>
          <site name="EPL_p2" pos="0.026 0.0080 0"/>
          <site name="EPB_p1" pos="0.006 0.0090 0"/>
          <site name="APB_p1" pos="0.008 -0.004 0.0075"/>
          <site name="ADP_p1" pos="0.008 -0.002 -0.0075"/>
          <body name="thumb_distal" pos="0.030 0 0">
            <joint name="TIP" type="hinge" axis="0 0 -1" range="-0.3 1.2"
                   stiffness="0.02" springref="0.0603" damping="0.0015" armature="5e-6"/>
            <geom name="thumb_distal" type="capsule" fromto="0 0 0 0.018 0 0" size="0.0075" mass="0.008"/>
            <!-- The thumb's silicone pad, on its palmar side. -->
            <geom name="thumb_pad" type="sphere" pos="0.016 -0.002 0" size="0.008" mass="0.002"
                  rgba="0.9 0.6 0.6 1"/>
            <site name="FPL_d1" pos="0.007 -0.0065 0"/>
            <site name="EPL_d1" pos="0.005 0.0065 0"/>
          </body>
        </body>
      </body>
    </frame>

    <!-- The rotary dimmer: a knob on a vertical shaft out of a panel under the fingertip. Its angle (the
         pot's wiper) turns positive about +z: the index pad on its top face drags it back (-x) on the +y
         side of the shaft, the thumb's pad on its +y rim curls it the same way. -->
    <frame name="dimmer_panel" pos="0.072 -0.014 0.1165">
      <geom name="dimmer_panel" type="box" pos="0 0 -0.0145" size="0.035 0.035 0.002" rgba="0.9 0.9 0.9 1"/>
      <body name="knob">
        <joint name="knob" type="hinge" axis="0 0 1" range="0 4.712" frictionloss="0.010"
               solreffriction="0.002 1" solimpfriction="0.9999 0.9999 0.001"
               damping="0.002" armature="2e-5"/>
        <geom name="knob" type="cylinder" fromto="0 0 -0.0125 0 0 0" size="0.022" mass="0.02"
              rgba="0.3 0.3 0.3 1"/>
        <geom name="knob_mark" type="box" pos="0.013 0 0.0002" size="0.004 0.001 0.0002" rgba="1 1 1 1"/>
      </body>
    </frame>
  </worldbody>

  <contact>
    <!-- Soft silicone on a rubber-gripped knob. -->
    <pair name="pad_knob" geom1="pad" geom2="knob" condim="3" friction="0.9 0.9"
          solref="0.012 1" solimp="0.3 0.95 0.004"/>
    <pair name="thumb_knob" geom1="thumb_pad" geom2="knob" condim="3" friction="0.9 0.9"
          solref="0.012 1" solimp="0.3 0.95 0.004"/>
  </contact>

  <tendon>
    <spatial name="FDP">
      <site site="FDP_palm"/>
      <site site="FDP_p1"/>
      <site site="FDP_p2"/>
      <site site="FDP_m1"/>
      <site site="FDP_m2"/>
      <site site="FDP_d1"/>
    </spatial>
    <spatial name="FDS">
      <site site="FDS_palm"/>
      <site site="FDS_p1"/>
      <site site="FDS_p2"/>
      <site site="FDS_m1"/>
    </spatial>
    <spatial name="EI">
      <site site="EI_palm"/>
      <site site="EI_p1"/>
      <site site="EI_p2"/>
      <site site="EI_m1"/>
      <site site="EI_m2"/>
      <site site="EI_d1"/>
    </spatial>
    <spatial name="RI">
      <site site="RI_palm"/>
      <site site="RI_p1"/>
    </spatial>
    <spatial name="PI">
      <site site="PI_palm"/>
      <site site="PI_p1"/>
    </spatial>
    <spatial name="LUM">
      <site site="LUM_palm"/>
      <site site="LUM_p1"/>
      <site site="LUM_p2"/>
      <site site="LUM_m1"/>
      <site site="LUM_m2"/>
      <site site="LUM_d1"/>
    </spatial>
    <spatial name="FPL">
      <site site="FPL_base"/>
      <site site="FPL_m1"/>
      <site site="FPL_m2"/>
      <site site="FPL_p1"/>
      <site site="FPL_p2"/>
      <site site="FPL_d1"/>
    </spatial>
    <spatial name="FPB">
      <site site="FPB_base"/>
      <site site="FPB_m1"/>
      <site site="FPB_m2"/>
      <site site="FPB_p1"/>
    </spatial>
    <spatial name="EPL">
      <site site="EPL_base"/>
      <site site="EPL_m1"/>
      <site site="EPL_m2"/>
      <site site="EPL_p1"/>
      <site site="EPL_p2"/>
      <site site="EPL_d1"/>
    </spatial>
    <spatial name="EPB">
      <site site="EPB_base"/>
      <site site="EPB_m1"/>
      <site site="EPB_m2"/>
      <site site="EPB_p1"/>
    </spatial>
    <spatial name="APL">
      <site site="APL_base"/>
      <site site="APL_m1"/>
    </spatial>
    <spatial name="APB">
      <site site="APB_base"/>
      <site site="APB_m1"/>
      <site site="APB_m2"/>
      <site site="APB_p1"/>
    </spatial>
    <spatial name="ADP">
      <site site="ADP_base"/>
      <site site="ADP_m1"/>
      <site site="ADP_m2"/>
      <site site="ADP_p1"/>
    </spatial>
    <spatial name="OPP">
      <site site="OPP_base"/>
      <site site="OPP_m1"/>
    </spatial>
  </tendon>

  <keyframe>
    <!-- Start pose before settling: index above the knob, thumb below it, floor tension everywhere. -->
    <key name="start" qpos="0 0.15 0.25 0.15 0 0.05 0.1 0.1 0"
         act="1.38 1.38 1.38 1.38 1.38 1.38 1.38 1.38 1.38 1.38 1.38 1.38 1.38 1.38"
         ctrl="1.38 1.38 1.38 1.38 1.38 1.38 1.38 1.38 1.38 1.38 1.38 1.38 1.38 1.38"/>
  </keyframe>

  <actuator>
    <general name="FDP" class="motor" tendon="FDP"/>
    <general name="FDS" class="motor" tendon="FDS"/>
    <general name="EI" class="motor" tendon="EI"/>
    <general name="RI" class="motor" tendon="RI"/>
    <general name="PI" class="motor" tendon="PI"/>
    <general name="LUM" class="motor" tendon="LUM"/>
    <general name="FPL" class="motor" tendon="FPL"/>
    <general name="FPB" class="motor" tendon="FPB"/>
    <general name="EPL" class="motor" tendon="EPL"/>
    <general name="EPB" class="motor" tendon="EPB"/>
    <general name="APL" class="motor" tendon="APL"/>
    <general name="APB" class="motor" tendon="APB"/>
    <general name="ADP" class="motor" tendon="ADP"/>
    <general name="OPP" class="motor" tendon="OPP"/>
  </actuator>
</mujoco>
