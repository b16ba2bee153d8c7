<!-- mjdrive car: a ~1,300 kg sedan. Angles in radians (the world compiler sets angle="radian").
     Frame: x forward, y left, z up; the body origin sits at axle height (wheel radius).
     Wheelbase 2.70 m, track 1.60 m, wheel radius 0.35 m, max steering angle 0.61 rad (35 deg).
     Wheels are in geom group 2: the frontal cameras, which cannot see them under the hood, skip
     that group (each tessellated ellipsoid is ~1,000 triangles on a CPU rasteriser).
     Collision bits: car geoms contype=2 conaffinity=1, so they touch the static world
     (contype=1 conaffinity=2) but never each other: wheels cannot hit the chassis. -->
<mujoco>
  <default>
    <default class="car">
      <geom contype="2" conaffinity="1" condim="3" friction="1.0 0.005 0.0001"/>
      <default class="wheel">
        <geom type="ellipsoid" size="0.35 0.12 0.35" mass="20" rgba="0.08 0.08 0.08 1"
              friction="1.2 0.005 0.0001" condim="6" group="2"/>
        <joint type="hinge" axis="0 1 0" damping="0.2" frictionloss="6" armature="0.1"/>
      </default>
      <default class="steer">
        <joint type="hinge" axis="0 0 1" range="-0.61 0.61" limited="true" damping="20" armature="0.5"/>
      </default>
      <default class="body_visual">
        <geom contype="0" conaffinity="0" mass="0" group="1"/>
      </default>
    </default>
  </default>
  <asset>
    <material name="car_paint" rgba="0.75 0.10 0.10 1" specular="0.6" shininess="0.6"/>
    <material name="car_glass" rgba="0.15 0.18 0.22 1" specular="0.8" shininess="0.9"/>
  </asset>
  <worldbody>
    <body name="car" pos="0 0 0.36" childclass="car">
      <freejoint name="car_root"/>
      <site name="car_center" pos="0 0 0" size="0.05"/>
      <geom name="chassis" type="box" pos="0 0 0.25" size="2.25 0.88 0.33" mass="1220" material="car_paint"/>
      <geom name="cabin" type="box" pos="-0.25 0 0.80" size="1.25 0.80 0.25" material="car_glass" class="body_visual"/>
      <body name="front_left_steer" pos="1.35 0.80 0">
        <joint name="steer_front_left" class="steer"/>
        <inertial pos="0 0 0" mass="2" diaginertia="0.05 0.05 0.05"/>
        <body name="front_left_wheel">
          <joint name="spin_front_left" class="wheel"/>
          <geom name="wheel_front_left" class="wheel"/>
        </body>
      </body>
      <body name="front_right_steer" pos="1.35 -0.80 0">
        <joint name="steer_front_right" class="steer"/>
        <inertial pos="0 0 0" mass="2" diaginertia="0.05 0.05 0.05"/>
        <body name="front_right_wheel">
          <joint name="spin_front_right" class="wheel"/>
          <geom name="wheel_front_right" class="wheel"/>
        </body>
      </body>
      <body name="rear_left_wheel" pos="-1.35 0.80 0">
        <joint name="spin_rear_left" class="wheel"/>
        <geom name="wheel_rear_left" class="wheel"/>
      </body>
      <body name="rear_right_wheel" pos="-1.35 -0.80 0">
        <joint name="spin_rear_right" class="wheel"/>
        <geom name="wheel_rear_right" class="wheel"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="steer_front_left" joint="steer_front_left" kp="4000" dampratio="1" ctrlrange="-0.61 0.61"/>
    <position name="steer_front_right" joint="steer_front_right" kp="4000" dampratio="1" ctrlrange="-0.61 0.61"/>
    <!-- throttle: torque on the rear wheels, ctrl in [0, 1] -->
    <motor name="drive_rear_left" joint="spin_rear_left" gear="650" ctrlrange="0 1"/>
    <motor name="drive_rear_right" joint="spin_rear_right" gear="650" ctrlrange="0 1"/>
    <!-- brakes: torque = -ctrl * 1500 * wheel speed (a damper whose strength is the pedal) -->
    <general name="brake_front_left" joint="spin_front_left" gaintype="affine" gainprm="0 0 -1500" ctrlrange="0 1"/>
    <general name="brake_front_right" joint="spin_front_right" gaintype="affine" gainprm="0 0 -1500" ctrlrange="0 1"/>
    <general name="brake_rear_left" joint="spin_rear_left" gaintype="affine" gainprm="0 0 -1500" ctrlrange="0 1"/>
    <general name="brake_rear_right" joint="spin_rear_right" gaintype="affine" gainprm="0 0 -1500" ctrlrange="0 1"/>
  </actuator>
  <sensor>
    <velocimeter name="car_velocity" site="car_center"/>
    <framepos name="car_position" objtype="site" objname="car_center"/>
  </sensor>
</mujoco>
