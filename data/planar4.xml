<!-- planar4: a planar 4-link arm moving in the world x-z plane, for docs/examples/own_robot.py.
     Four hinge joints about the world y axis; at q = 0 the arm points straight up (+z), and a
     positive angle tilts the links towards +x.  Capsule links; the task site "tip" at the end
     of link 4.  One file for MuJoCo and Pinocchio: no joint-less bodies (DESIGN.md section 3),
     each link offset on the next jointed body's pos, the site on the last link.
     Every number's origin: data/README.md, section "planar4". -->
<mujoco model="planar4">
  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>
  <option timestep="0.0005" gravity="0 0 -9.81"/>
  <default>
    <!-- damping 0 so that Pinocchio's RNEA (which has no joint damping) is MuJoCo's exact
         inverse dynamics; armature = reflected rotor inertia, in both models' M(q) -->
    <joint type="hinge" axis="0 1 0" range="-2.6 2.6" damping="0" armature="0.005"
           frictionloss="0"/>
    <geom contype="0" conaffinity="0" rgba="0.75 0.75 0.78 1"/>
  </default>
  <worldbody>
    <light name="sun" pos="0 -2 2" dir="0 1 -1" directional="true"/>
    <geom name="base" type="cylinder" size="0.05 0.04" pos="0 0 -0.04" rgba="0.3 0.3 0.33 1"/>
    <!-- link i: length L, radius r, mass m; inertia of a solid cylinder about its centre
         (axial m r^2/2, transverse m (3 r^2 + L^2)/12), centre of mass at L/2 -->
    <body name="link1" pos="0 0 0">
      <!-- L 0.30 m, r 0.03 m, m 1.2 kg -->
      <inertial pos="0 0 0.15" mass="1.2" diaginertia="0.00927 0.00927 0.00054"/>
      <joint name="j1"/>
      <geom name="link1_geom" type="capsule" size="0.03" fromto="0 0 0 0 0 0.3"/>
      <body name="link2" pos="0 0 0.3">
        <!-- L 0.25 m, r 0.025 m, m 0.9 kg -->
        <inertial pos="0 0 0.125" mass="0.9" diaginertia="0.004828125 0.004828125 0.00028125"/>
        <joint name="j2"/>
        <geom name="link2_geom" type="capsule" size="0.025" fromto="0 0 0 0 0 0.25"/>
        <body name="link3" pos="0 0 0.25">
          <!-- L 0.20 m, r 0.02 m, m 0.6 kg -->
          <inertial pos="0 0 0.1" mass="0.6" diaginertia="0.00206 0.00206 0.00012"/>
          <joint name="j3"/>
          <geom name="link3_geom" type="capsule" size="0.02" fromto="0 0 0 0 0 0.2"/>
          <body name="link4" pos="0 0 0.2">
            <!-- L 0.15 m, r 0.015 m, m 0.3 kg -->
            <inertial pos="0 0 0.075" mass="0.3" diaginertia="0.000579375 0.000579375 0.00003375"/>
            <joint name="j4"/>
            <geom name="link4_geom" type="capsule" size="0.015" fromto="0 0 0 0 0 0.15"/>
            <site name="tip" pos="0 0 0.15" size="0.01"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <!-- torque limits [N m]: 3x the largest static gravity torque (arm horizontal), rounded up -->
    <motor name="m1" joint="j1" gear="1" ctrlrange="-36 36"/>
    <motor name="m2" joint="j2" gear="1" ctrlrange="-15 15"/>
    <motor name="m3" joint="j3" gear="1" ctrlrange="-5 5"/>
    <motor name="m4" joint="j4" gear="1" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
