"""The composite: virtual objects drawn into a video (or an RGB-D sequence), hidden where the real scene is nearer.

One home for the whole stage (developer notes: docs/composite.md):

* `config`: `CompositeConfig`, every option (tracker and outputs included), and `CompositeResult`;
* `inputs`: what a run reads, resolved once: workspace or mesh alone, placements, frames, pose source, camera;
* `outputs`: every output claimed the same way before any work, and the recorded config;
* `run`: `run_composite(cfg)`, the stage and its frame loop; `passes`: what a per-frame pass is; `pass_list`:
  the passes a run applies, in order;
* `frames`: one frame's compositing; `poses`: the pose sources; `occluder`: the scene mesh as depth mask;
* `placement`: --at and friends against a workspace; `preview`: the --preview image; `rgbd`: an RGB-D folder.

Pixels and meshes are drawn by `render/` (arrays and pyrender only), poses come from `track/`.
"""
