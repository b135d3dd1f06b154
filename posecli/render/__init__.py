"""Pictures of posed bodies: a numpy z-buffer rasteriser, a camera framed on a whole sequence,
two-light shading with smooth normals, a floor with a contact shadow, overlays, encoders.

Nothing here needs a display, a GPU or OpenGL; Pillow encodes the pictures and FFmpeg (from the
``imageio-ffmpeg`` wheel, ``posecli[video]``) the MP4 videos.

A layer below the writers: it turns arrays (posed vertices, faces, joints) into pictures and
bytes, and imports only kernels, errors and limits; :mod:`posecli.writers.images` poses the
frames and writes the files.
"""
