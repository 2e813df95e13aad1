# Crytek Sponza, decimated (63,084 triangles, positions only) from the shared assets directory.
# The asset has no materials: they, the lights and the camera are assigned here. Penumbra class:
# a sun (0.5 deg radius) and a gradient sky through the open roof, plus six small lanterns under the
# ground-floor arcades.  Units: metres (the glTF's node scale 0.008 is applied by the loader).
name: sponza
label: "Sponza (Crytek, decimated 63k)"
mesh: "{assets}/sponza/Sponza_LowPoly.gltf"
stand_in: sponza_proxy
materials:
  default: {albedo: [0.66, 0.58, 0.46]}
  groups:
    Mesh_0: {albedo: [0.66, 0.58, 0.46], name: sandstone}        # 58,635 tris: the building
    Mesh_0.001: {albedo: [0.50, 0.32, 0.24], name: roof_tiles}   # 4,449 tris: roof (y > 10 m)
# lanterns: 0.4 x 0.4 m quads 0.15-0.4 m under the arcade ceilings (checked by ray casts), facing down
quads:
  - {center: [-6.0, 2.6, -3.8], u: [0.4, 0, 0], v: [0, 0, 0.4], facing: [0, -1, 0], emission: [110, 80, 42], name: lantern0}
  - {center: [0.0, 2.6, -3.8], u: [0.4, 0, 0], v: [0, 0, 0.4], facing: [0, -1, 0], emission: [110, 80, 42], name: lantern1}
  - {center: [6.0, 2.6, -3.8], u: [0.4, 0, 0], v: [0, 0, 0.4], facing: [0, -1, 0], emission: [110, 80, 42], name: lantern2}
  - {center: [-6.0, 2.6, 3.3], u: [0.4, 0, 0], v: [0, 0, 0.4], facing: [0, -1, 0], emission: [110, 80, 42], name: lantern3}
  - {center: [0.0, 2.6, 3.3], u: [0.4, 0, 0], v: [0, 0, 0.4], facing: [0, -1, 0], emission: [110, 80, 42], name: lantern4}
  - {center: [6.0, 2.6, 3.3], u: [0.4, 0, 0], v: [0, 0, 0.4], facing: [0, -1, 0], emission: [110, 80, 42], name: lantern5}
# sunlit floor ~ albedo/pi * L * (solid angle 2.39e-4 sr) * cos ~ 2 at exposure 1
sun: {direction: [0.30, 1.0, 0.12], radiance: [45000, 42000, 37000], angular_radius_deg: 0.5}
env: {zenith: [0.45, 0.65, 1.15], horizon: [0.95, 0.98, 1.0], ground: [0.25, 0.22, 0.18]}
# inside the atrium at the west end, looking east and up: ~4 % of primary rays see the sky
camera: {origin: [-9.0, 1.7, -0.3], target: [6.0, 6.5, -0.3], up: [0, 1, 0], vfov_deg: 60}
exposure: 1.0
