<!-- Ball-bouncing scene: the WAM of wam7.xml, a table-tennis ball and a floor.
     Numbers and their sources: data/README.md. -->
<mujoco model="wam7_bouncing">
  <include file="wam7.xml"/>
  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>
  <worldbody>
    <light name="sun" pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="3 3 0.1" pos="0 0 -0.59" contype="2" conaffinity="2"
          rgba="0.85 0.85 0.85 1"/>
    <body name="ball" pos="0 0 1.5">
      <freejoint name="ball"/>
      <!-- 2.7 g, r = 0.02 m; frictionless (condim 1); restitution from direct-format
           solref (-stiffness -damping): e ~ 0.855 at 0.1-1 ms steps. priority makes the
           ball's contact parameters win over the racket's and the floor's. -->
      <geom name="ball" type="sphere" size="0.02" contype="3" conaffinity="3"
            condim="1" priority="1" solref="-1e6 -103" rgba="1 0.55 0 1"/>
      <inertial pos="0 0 0" mass="0.0027" diaginertia="7.2e-7 7.2e-7 7.2e-7"/>
    </body>
  </worldbody>
</mujoco>
