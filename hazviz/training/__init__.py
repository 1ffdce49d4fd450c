"""Training of the canonical-view detector (``hazviz train``, :mod:`.cli`). torch is imported only
inside the functions here (the ``[train]`` extra); nothing at run time imports this package."""
