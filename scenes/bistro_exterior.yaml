# Amazon Lumberyard Bistro, exterior: the user's own copy under the assets directory (not shipped).
name: bistro_exterior
label: "Bistro exterior (user asset)"
mesh:
  - "{assets}/bistro/Exterior.glb"
  - "{assets}/bistro/Exterior.gltf"
  - "{assets}/bistro/Exterior.obj"
  - "{assets}/bistro/BistroExterior.glb"
  - "{assets}/bistro/BistroExterior.gltf"
  - "{assets}/bistro/BistroExterior.obj"
stand_in: bistro_exterior_proxy
materials:
  from_file: true
  emission_scale: 50.0
  default: {albedo: [0.6, 0.6, 0.6]}
sun: {direction: [-0.55, 0.18, 0.35], radiance: [3000, 1800, 900], angular_radius_deg: 0.5}
env: {zenith: [0.05, 0.08, 0.20], horizon: [0.45, 0.30, 0.20], ground: [0.03, 0.03, 0.03]}
camera: auto
exposure: 1.0
