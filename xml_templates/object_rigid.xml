    <!-- Rigid twin: $parts convex parts (CoACD) of the object surface, mass $mass kg. -->
    <body name="object" pos="$object_offset">
      <freejoint name="object_free"/>
      <inertial pos="$com" mass="$mass" fullinertia="$inertia"/>
$geoms
    </body>
