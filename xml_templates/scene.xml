<!-- mjdefgrasp object scene. Written by `mjdefgrasp build` from xml_templates/scene.xml.
     Object: $object_name ($object_description). Material: $material_summary.
     Load after `import mjdefgrasp` (registers the co-rotational plugin) or with mjdefgrasp.scene.load_model. -->
<mujoco model="$model_name">
  <compiler angle="radian" autolimits="true"/>

  <!-- Flex elasticity is integrated implicitly only by the discrete integrator. CG suits soft 3D
       meshes, Newton stiff ones (SceneConfig.solver explains); iterations=1000 lets the M+K inner
       solve converge at E = 2e9 Pa, where the default 100 leaves qacc_smooth under-converged.
       Elliptic cones with a high impratio stiffen tangential contact so a squeezed object does not
       creep out of the grasp. -->
  <option timestep="$timestep" integrator="discrete" solver="$solver" cone="elliptic" impratio="$impratio"
          tolerance="$tolerance" iterations="$iterations" gravity="0 0 -9.81"/>
  <size memory="$memory"/>

  <visual>
    <global offwidth="1280" offheight="960"/>
    <quality shadowsize="4096"/>
    <headlight ambient="0.3 0.3 0.3" diffuse="0.4 0.4 0.4"/>
  </visual>
  <statistic center="0 0 0.05" extent="0.25"/>

  <custom>
    <text name="mjdefgrasp_object" data="$object_name"/>
    <text name="mjdefgrasp_material" data="$material_model"/>
    <!-- mesh frame -> world: world = mesh + offset [m] (grasp poses are given in the mesh frame) -->
    <numeric name="mjdefgrasp_object_offset" data="$object_offset"/>
    <numeric name="mjdefgrasp_material_params" data="$material_params"/>
  </custom>
$extension
  <default>
    <default class="platform">
      <geom type="box" rgba="0.55 0.57 0.6 1" friction="$platform_friction" solref="$contact_solref" group="0"/>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.2 0.3 0.4" rgb2="0.1 0.2 0.3" width="256" height="256"/>
    <material name="floor" texture="grid" texrepeat="8 8" reflectance="0.1"/>
$assets
  </asset>

  <worldbody>
    <light name="key" pos="0.25 -0.3 0.6" dir="-0.4 0.5 -1" castshadow="true" diffuse="0.8 0.8 0.8"/>
    <light name="fill" pos="-0.3 0.2 0.5" dir="0.5 -0.3 -1" castshadow="false" diffuse="0.35 0.35 0.35"/>
    <camera name="overview" pos="0.28 -0.28 0.22" xyaxes="0.707 0.707 0 -0.35 0.35 0.868" fovy="45"/>
    <camera name="front" pos="0 -0.35 0.06" xyaxes="1 0 0 0 0 1" fovy="40"/>
    <geom name="floor" type="plane" size="0.5 0.5 0.01" pos="0 0 $floor_z" material="floor" contype="0" conaffinity="0"/>

    <!-- Support platform; lowered during pickup through a position-controlled slide, so it
         carries real velocity. gravcomp: the actuator holds position, not the platform's weight. -->
    <body name="platform" gravcomp="1">
      <joint name="platform_z" type="slide" axis="0 0 1" range="$platform_range"/>
      <geom name="platform" class="platform" size="$platform_half_size" pos="0 0 $platform_centre_z" mass="$platform_mass"/>
    </body>

$object
  </worldbody>

  <actuator>
    <position name="platform_lift" joint="platform_z" kp="$platform_kp" kv="$platform_kv" ctrlrange="$platform_range"/>
  </actuator>
</mujoco>
