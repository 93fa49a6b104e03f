"""Physics-based optical flow: muscle actuations measured from video (paper §3, its ref. [7]).

The paper's first step measures each training expression's muscle actuation from video
before the fast template tracker learns it. Here the generic face mesh is registered to the
person's neutral frame (:mod:`~facetrack_cli.flow.registration`); the FEM's static muscle
basis Φ = K⁻¹F, seen through that camera, says how every node and so every pixel of the face
moves per unit activation (:mod:`~facetrack_cli.flow.motion`); and the activations, head
motion and lighting of a frame are the bounded least-squares fit of that motion to the
frame's brightness (:mod:`~facetrack_cli.flow.direct`, solved by
:mod:`~facetrack_cli.flow.bounded`).

Knows the face model (``fem``) and images; nothing here reads files or knows of templates.
"""
