"""navigator: the patient's MRI head model and planned coil targets, checked, for `tmsbot plan`.

Rooms: ``head_model`` (scalp surface from arrays: a T1 volume by threshold and marching cubes,
face/defacing check), ``head_files`` (SimNIBS ``.msh``, STL/OBJ/PLY, GIfTI, NIfTI readers),
``targets`` (a planned target, SimNIBS ``matsimnibs`` convention, a target from a cortical
point), ``target_formats/`` (one module a foreign navigator's file), ``checks`` (orthonormal,
units, side of the head, coil axes), ``registration`` (MRI scalp to a camera head cloud, its
predicted TRE), ``slip`` (re-fits drifting from the registration in use), ``config`` and
``cli`` (``tmsbot plan``). Coordinates: the T1's world coordinates (RAS, mm) via its affine.
"""
