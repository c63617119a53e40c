"""The simulation layer: a deck per design point, the engine, the job directories.

``deck`` renders the LIGGGHTS input (``geometry`` the tube and floor meshes, ``rolling`` the
rolling-friction convention), ``engine`` runs LIGGGHTS, ``backends`` choose where (this machine or
SLURM), ``jobs`` keeps one directory per (case, point, seed), ``lock`` guards a work directory,
``workdir`` its layout, ``records`` saves and restores run records, and ``runner`` is the
run context that ties them together (:class:`rkbcal.run.runner.Runner`).
"""
