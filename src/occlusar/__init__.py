"""occlusar: photos of a real scene become an invisible depth mask under virtual objects in video."""

__version__ = "0.1.0"
