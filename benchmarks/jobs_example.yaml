# occlusar batch benchmarks/jobs_example.yaml   (format: occlusar.bench.batch; gates: occlusar.bench.gates)
# Runs unattended, continues past a failing job, records outcomes in OUT/batch_state.json, exits non-zero
# if a step or a gate failed, and skips jobs already done when run again (their gates are checked again).
# Paths are relative to this file. The CI batch is data/ci_jobs.yaml.
out: ../batch_results
jobs:
  - name: synth_rich                  # a seeded synthetic scene, every step (reconstruct ... fuse)
    kind: synthetic
    options: {seed: 0, photos: 24, frames: 90}
    gates: {min_registered: 24, min_iou: 0.9, max_ate_cm: 1.0}
  - name: synth_specular
    kind: synthetic
    steps: [reconstruct, bare, track, composite, composite_baselines]
    options: {seed: 0, photos: 24, frames: 90, specular: true}
  - name: sample_scene                # a scene folder in occlusar synth's layout (bundled)
    kind: scene
    dataset: ../data/sample_scene
    steps: [reconstruct, bare, track, composite, composite_baselines]
  - name: micmac_wall                 # real photos; scored against micmac_orientation/ when present
    kind: photos
    dataset: ../data/micmac_mur_saint_martin
    gates: {min_registered: 4, max_ref_centre_cm: 1.5}
  - name: gravillon                   # after `occlusar fetch gravillon`
    kind: photos
    dataset: ../data/gravillon/photos
    gates: {min_registered: 4}
  # sets of ../shared/datasets, where that folder exists:
  # - {name: temple_sparse_ring, kind: photos, dataset: ../../shared/datasets/temple_sparse_ring}
  # - {name: tum_fr1_rpy_300, kind: rgbd, dataset: ../../shared/datasets/tum_fr1_rpy, options: {max_frames: 300}}
