"""Rendering the face model to images: camera, textures, rasterizer, scene (numpy + OpenCV)."""
