# occlusar batch benchmarks/jobs_example.yaml   (format: occlusar.bench.batch)
# Runs unattended, continues past a failing job, records outcomes in OUT/batch_state.json,
# exits non-zero if any job failed, and skips jobs already done when run again.
out: ../bench_results/batch
jobs:
  - name: synth_rich
    kind: synthetic
    options: {seed: 0, photos: 24, frames: 90}
  - name: synth_low_texture
    kind: synthetic
    options: {seed: 0, photos: 24, frames: 90, texture: low}
  - name: synth_specular
    kind: synthetic
    steps: [reconstruct, bare, track, composite]
    options: {seed: 0, photos: 24, frames: 90, specular: true}
  - name: temple_sparse_ring
    kind: photos
    dataset: ../../shared/datasets/temple_sparse_ring
  - name: tum_fr1_rpy_300
    kind: rgbd
    dataset: ../../shared/datasets/tum_fr1_rpy
    options: {max_frames: 300}
