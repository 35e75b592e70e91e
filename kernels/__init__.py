"""Taichi kernels of tinode: flat arrays in, flat arrays out.

Nothing here knows about URDF files, CSV or torch modules; the library in
``tinode`` compiles those into the arrays these kernels take.
"""
