"""The rerun recording: entity paths, what a recording holds for good and per frame, its layouts,
and where it goes (a file, a viewer, memory). ``hazviz run`` and ``hazviz demo`` live here too.

Nothing here imports viser or the app; the app's worker hands its results to :mod:`.sink`.
"""
