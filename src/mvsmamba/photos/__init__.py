"""The road from a folder of photographs to a COLMAP model (pycolmap SfM, cached), the index of what became of
each photo, and the pictures and summary at the end of an evaluation (``data=photos``, docs/photos.md)."""
