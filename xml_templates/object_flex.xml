    <!-- Deformable object: $nodes nodes, $elements tetrahedra, mass $mass kg = density x volume.
         flexcomp shares the mass equally among the vertices; mjdefgrasp's loader
         (mjdefgrasp.scene.load.load_spec) lumps it by tetrahedron volume instead. -->
    <flexcomp name="object" type="$flex_type" dim="3" pos="$object_offset" $flex_data
              mass="$mass" radius="$flex_radius" rgba="$rgba">
      <contact condim="3" friction="$friction" solref="$contact_solref" solimp="$contact_solimp"
               selfcollide="none"/>
      <elasticity young="$young" poisson="$poisson" damping="$damping"/>
$flex_children
    </flexcomp>
