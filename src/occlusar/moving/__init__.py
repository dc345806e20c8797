"""Moving occluders: things the photos never saw (a person, a door) that pass in front of a virtual object.

`plate` renders the textured reconstruction at a frame's pose (the background plate), `detect` compares the
frame with it (what is not the scene), `depth` decides how near such a thing is (the contact rule), and
`frame_pass` applies all three to one frame's composited patches.
"""
