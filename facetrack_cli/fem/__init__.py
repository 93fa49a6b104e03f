"""The physically based face model: shell elements, assembly, mesh, muscles, dynamics.

numpy/scipy only; nothing here knows of images.
"""
