<!--
  RoboSumo Ant-vs-Ant (thesis section 4.2.2; RoboSumo-Ant-vs-Ant-v0 of openai/robosumo), written for
  cascade-rl from that environment's published facts, not copied from its files (which carry no
  licence): see src/env/robosumo.rs for every number and its source.

  Scene: a square tatami (a box of half-size 2.3 x 2.3 x 0.25 whose top is at z = 0.5) on a floor
  plane, a ring of four thin border cylinders at x, y = +-2 on its top; RK4, timestep 0.01.
  Players: two ants (Gymnasium's / RoboSumo's four-legged body: torso sphere 0.25, capsule legs of
  radius 0.08, hips +-30 degrees, ankles 30..70 degrees, 8 motors of gear 150), each scoped by a
  name prefix "ant0/" / "ant1/" and a default class of its own with RoboSumo's geom density 10
  (RoboSumo's scene builder overrides the body file's 5). The bodies start at (+-1.5, 0, 0.75),
  RoboSumo's compile-time placement; every reset moves them (src/env/robosumo.rs).
-->
<mujoco model="robosumo_ant_vs_ant">
  <compiler angle="degree" inertiafromgeom="true"/>
  <option integrator="RK4" timestep="0.01"/>
  <default>
    <joint armature="1" damping="1" limited="true"/>
    <default class="ant0">
      <geom conaffinity="1" condim="3" density="10" friction="1 0.5 0.5" margin="0.01" rgba="0.5 0.25 0.25 1"/>
      <motor ctrllimited="true" ctrlrange="-1 1"/>
    </default>
    <default class="ant1">
      <geom conaffinity="1" condim="3" density="10" friction="1 0.5 0.5" margin="0.01" rgba="0.25 0.5 0.5 1"/>
      <motor ctrllimited="true" ctrlrange="-1 1"/>
    </default>
  </default>
  <worldbody>
    <light directional="true" diffuse="1 1 1" specular="0.5 0.5 0.5" pos="0 0 1.3" dir="0 0 -1.3"/>
    <geom name="floor" type="plane" size="20 20 0.125" pos="0 0 -0.025" contype="1" conaffinity="1" condim="3" friction="1 0.1 0.1" rgba="0.2 0.2 0.2 1"/>
    <geom name="tatami" type="box" size="2.3 2.3 0.25" pos="0 0 0.25" contype="1" conaffinity="1" condim="3" friction="1 0.1 0.1" rgba="0.65 0.57 0.31 1"/>
    <geom name="topborder" type="cylinder" size="0.03" fromto="-2 2 0.5  2 2 0.5" rgba="0.18 0.23 0.38 1"/>
    <geom name="rightborder" type="cylinder" size="0.03" fromto="2 -2 0.5  2 2 0.5" rgba="0.18 0.23 0.38 1"/>
    <geom name="bottomborder" type="cylinder" size="0.03" fromto="-2 -2 0.5  2 -2 0.5" rgba="0.18 0.23 0.38 1"/>
    <geom name="leftborder" type="cylinder" size="0.03" fromto="-2 -2 0.5  -2 2 0.5" rgba="0.18 0.23 0.38 1"/>
    <body name="ant0/torso" pos="1.5 0 0.75" childclass="ant0">
      <geom name="ant0/torso_geom" type="sphere" size="0.25"/>
      <joint name="ant0/root" type="free" armature="0" damping="0" limited="false" margin="0.01"/>
      <body name="ant0/front_left_leg">
        <geom name="ant0/aux_1_geom" type="capsule" size="0.08" fromto="0.0 0.0 0.0 -0.2 0.2 0.0"/>
        <body name="ant0/aux_11" pos="-0.2 0.2 0.0">
          <joint name="ant0/hip_1" type="hinge" axis="0 0 1" range="-30 30"/>
          <geom name="ant0/front_left_leg_geom" type="capsule" size="0.08" fromto="0.0 0.0 0.0 -0.2 0.2 0.0"/>
          <body name="ant0/aux_12" pos="-0.2 0.2 0.0">
            <joint name="ant0/ankle_1" type="hinge" axis="1 1 0" range="-70 -30"/>
            <geom name="ant0/front_left_ankle_geom" type="capsule" size="0.08" fromto="0.0 0.0 0.0 -0.4 0.4 0.0"/>
          </body>
        </body>
      </body>
      <body name="ant0/front_right_leg">
        <geom name="ant0/aux_2_geom" type="capsule" size="0.08" fromto="0.0 0.0 0.0 0.2 0.2 0.0"/>
        <body name="ant0/aux_21" pos="0.2 0.2 0.0">
          <joint name="ant0/hip_2" type="hinge" axis="0 0 1" range="-30 30"/>
          <geom name="ant0/front_right_leg_geom" type="capsule" size="0.08" fromto="0.0 0.0 0.0 0.2 0.2 0.0"/>
          <body name="ant0/aux_22" pos="0.2 0.2 0.0">
            <joint name="ant0/ankle_2" type="hinge" axis="-1 1 0" range="30 70"/>
            <geom name="ant0/front_right_ankle_geom" type="capsule" size="0.08" fromto="0.0 0.0 0.0 0.4 0.4 0.0"/>
          </body>
        </body>
      </body>
      <body name="ant0/back_left_leg">
        <geom name="ant0/aux_3_geom" type="capsule" size="0.08" fromto="0.0 0.0 0.0 -0.2 -0.2 0.0"/>
        <body name="ant0/aux_31" pos="-0.2 -0.2 0.0">
          <joint name="ant0/hip_3" type="hinge" axis="0 0 1" range="-30 30"/>
          <geom name="ant0/back_left_leg_geom" type="capsule" size="0.08" fromto="0.0 0.0 0.0 -0.2 -0.2 0.0"/>
          <body name="ant0/aux_32" pos="-0.2 -0.2 0.0">
            <joint name="ant0/ankle_3" type="hinge" axis="-1 1 0" range="-70 -30"/>
            <geom name="ant0/back_left_ankle_geom" type="capsule" size="0.08" fromto="0.0 0.0 0.0 -0.4 -0.4 0.0"/>
          </body>
        </body>
      </body>
      <body name="ant0/back_right_leg">
        <geom name="ant0/aux_4_geom" type="capsule" size="0.08" fromto="0.0 0.0 0.0 0.2 -0.2 0.0"/>
        <body name="ant0/aux_41" pos="0.2 -0.2 0.0">
          <joint name="ant0/hip_4" type="hinge" axis="0 0 1" range="-30 30"/>
          <geom name="ant0/back_right_leg_geom" type="capsule" size="0.08" fromto="0.0 0.0 0.0 0.2 -0.2 0.0"/>
          <body name="ant0/aux_42" pos="0.2 -0.2 0.0">
            <joint name="ant0/ankle_4" type="hinge" axis="1 1 0" range="30 70"/>
            <geom name="ant0/back_right_ankle_geom" type="capsule" size="0.08" fromto="0.0 0.0 0.0 0.4 -0.4 0.0"/>
          </body>
        </body>
      </body>
    </body>
    <body name="ant1/torso" pos="-1.5 0 0.75" childclass="ant1">
      <geom name="ant1/torso_geom" type="sphere" size="0.25"/>
      <joint name="ant1/root" type="free" armature="0" damping="0" limited="false" margin="0.01"/>
      <body name="ant1/front_left_leg">
        <geom name="ant1/aux_1_geom" type="capsule" size="0.08" fromto="0.0 0.0 0.0 -0.2 0.2 0.0"/>
        <body name="ant1/aux_11" pos="-0.2 0.2 0.0">
          <joint name="ant1/hip_1" type="hinge" axis="0 0 1" range="-30 30"/>
          <geom name="ant1/front_left_leg_geom" type="capsule" size="0.08" fromto="0.0 0.0 0.0 -0.2 0.2 0.0"/>
          <body name="ant1/aux_12" pos="-0.2 0.2 0.0">
            <joint name="ant1/ankle_1" type="hinge" axis="1 1 0" range="-70 -30"/>
            <geom name="ant1/front_left_ankle_geom" type="capsule" size="0.08" fromto="0.0 0.0 0.0 -0.4 0.4 0.0"/>
          </body>
        </body>
      </body>
      <body name="ant1/front_right_leg">
        <geom name="ant1/aux_2_geom" type="capsule" size="0.08" fromto="0.0 0.0 0.0 0.2 0.2 0.0"/>
        <body name="ant1/aux_21" pos="0.2 0.2 0.0">
          <joint name="ant1/hip_2" type="hinge" axis="0 0 1" range="-30 30"/>
          <geom name="ant1/front_right_leg_geom" type="capsule" size="0.08" fromto="0.0 0.0 0.0 0.2 0.2 0.0"/>
          <body name="ant1/aux_22" pos="0.2 0.2 0.0">
            <joint name="ant1/ankle_2" type="hinge" axis="-1 1 0" range="30 70"/>
            <geom name="ant1/front_right_ankle_geom" type="capsule" size="0.08" fromto="0.0 0.0 0.0 0.4 0.4 0.0"/>
          </body>
        </body>
      </body>
      <body name="ant1/back_left_leg">
        <geom name="ant1/aux_3_geom" type="capsule" size="0.08" fromto="0.0 0.0 0.0 -0.2 -0.2 0.0"/>
        <body name="ant1/aux_31" pos="-0.2 -0.2 0.0">
          <joint name="ant1/hip_3" type="hinge" axis="0 0 1" range="-30 30"/>
          <geom name="ant1/back_left_leg_geom" type="capsule" size="0.08" fromto="0.0 0.0 0.0 -0.2 -0.2 0.0"/>
          <body name="ant1/aux_32" pos="-0.2 -0.2 0.0">
            <joint name="ant1/ankle_3" type="hinge" axis="-1 1 0" range="-70 -30"/>
            <geom name="ant1/back_left_ankle_geom" type="capsule" size="0.08" fromto="0.0 0.0 0.0 -0.4 -0.4 0.0"/>
          </body>
        </body>
      </body>
      <body name="ant1/back_right_leg">
        <geom name="ant1/aux_4_geom" type="capsule" size="0.08" fromto="0.0 0.0 0.0 0.2 -0.2 0.0"/>
        <body name="ant1/aux_41" pos="0.2 -0.2 0.0">
          <joint name="ant1/hip_4" type="hinge" axis="0 0 1" range="-30 30"/>
          <geom name="ant1/back_right_leg_geom" type="capsule" size="0.08" fromto="0.0 0.0 0.0 0.2 -0.2 0.0"/>
          <body name="ant1/aux_42" pos="0.2 -0.2 0.0">
            <joint name="ant1/ankle_4" type="hinge" axis="1 1 0" range="30 70"/>
            <geom name="ant1/back_right_ankle_geom" type="capsule" size="0.08" fromto="0.0 0.0 0.0 0.4 -0.4 0.0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor class="ant0" joint="ant0/hip_1" gear="150"/>
    <motor class="ant0" joint="ant0/ankle_1" gear="150"/>
    <motor class="ant0" joint="ant0/hip_2" gear="150"/>
    <motor class="ant0" joint="ant0/ankle_2" gear="150"/>
    <motor class="ant0" joint="ant0/hip_3" gear="150"/>
    <motor class="ant0" joint="ant0/ankle_3" gear="150"/>
    <motor class="ant0" joint="ant0/hip_4" gear="150"/>
    <motor class="ant0" joint="ant0/ankle_4" gear="150"/>
    <motor class="ant1" joint="ant1/hip_1" gear="150"/>
    <motor class="ant1" joint="ant1/ankle_1" gear="150"/>
    <motor class="ant1" joint="ant1/hip_2" gear="150"/>
    <motor class="ant1" joint="ant1/ankle_2" gear="150"/>
    <motor class="ant1" joint="ant1/hip_3" gear="150"/>
    <motor class="ant1" joint="ant1/ankle_3" gear="150"/>
    <motor class="ant1" joint="ant1/hip_4" gear="150"/>
    <motor class="ant1" joint="ant1/ankle_4" gear="150"/>
  </actuator>
</mujoco>
