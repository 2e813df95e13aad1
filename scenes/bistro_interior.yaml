# Amazon Lumberyard Bistro, interior: the user's own copy under the assets directory (not shipped).
# Materials come from the file (glTF baseColorFactor / emissiveFactor); emissive materials become
# area lights, scaled by emission_scale (glTF emissive factors are in [0, 1]).
name: bistro_interior
label: "Bistro interior (user asset)"
mesh:
  - "{assets}/bistro/Interior.glb"
  - "{assets}/bistro/Interior.gltf"
  - "{assets}/bistro/Interior.obj"
  - "{assets}/bistro/BistroInterior.glb"
  - "{assets}/bistro/BistroInterior.gltf"
  - "{assets}/bistro/BistroInterior.obj"
stand_in: bistro_interior_proxy
materials:
  from_file: true
  emission_scale: 50.0
  default: {albedo: [0.6, 0.6, 0.6]}
camera: auto   # replace with {origin: [...], target: [...]} for your copy
exposure: 1.0
