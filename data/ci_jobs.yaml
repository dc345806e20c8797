# The CI batch (.ci/run): every bundled dataset end to end, with score gates that fail CI on a regression.
#   occlusar batch data/ci_jobs.yaml --out DIR     (format: occlusar.bench.batch; gates: occlusar.bench.gates)
# Paths are relative to this file. Each limit sits a margin beyond the figure measured on 2 cores (the commit
# that set it gives the run); a figure past its limit, or one that could not be measured, fails the batch.
out: ../ci_results/batch
jobs:
  # synthetic sample (photos, video, virtual objects, truth): SfM + dense mesh, tracking, occlusion masks
  - name: sample_scene
    kind: scene
    dataset: sample_scene
    steps: [reconstruct, track, composite]
    gates: {min_registered: 20, max_reproj_px: 0.6, max_rot_err_deg: 0.2, max_centre_err_pct: 0.5,
            min_mesh_faces: 50000, max_mesh_acc_cm: 1.0, min_fscore_2cm: 0.75,
            max_track_lost: 3, max_track_rot_deg: 0.3, max_track_centre_cm: 1.0,
            min_iou: 0.90, min_boundary_iou: 0.55}
  # MicMac's 4 real photos of a wall (EXIF orientation 8): all registered, a mesh, the scene frame fixed by its
  # control points (residuals in its ground units, metres), camera centres where MicMac's own solution puts them
  - name: micmac_wall
    kind: photos
    dataset: micmac_mur_saint_martin
    steps: [reconstruct]
    options: {gcp: Ground-Pts3D.xml, gcp_pixels: GroundMeasure.xml}
    gates: {min_registered: 4, max_reproj_px: 0.5, min_mesh_faces: 20000, max_gcp_rms_cm: 1.5,
            max_gcp_loo_rms_cm: 2.0, max_ref_centre_cm: 1.5, max_ref_ground_centre_cm: 5.0}
  # the RGB-D path: no RGB-D sequence is bundled, so a small seeded synthetic one is rendered (about 10 s)
  - name: synthetic_rgbd
    kind: synthetic
    steps: [fuse]
    options: {seed: 0, photos: 2, frames: 40, width: 320, height: 240, rgbd_noise: true}
    gates: {max_ate_cm: 1.0}
