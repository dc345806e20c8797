"""`occlusar studio`: a local web page on a workspace (viser): see the reconstruction, click to place objects with
composite's own placement geometry, set the scale from a known distance, save the placement file that
`composite --placement` and `export --placement` read.

Modules: `server` (the viser app and its callbacks), `scene` (what is read from the workspace and shown),
`objects` (the placed objects as composite options), `picking` (clicks to mesh points), `safety` (local by
default, a free port, read-only while another command writes, file names inside the workspace).
"""
