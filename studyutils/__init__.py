"""studyutils: the library behind the sonar scene-reconstruction study notebooks.

Sub-packages follow the paper's parts and data flows one way::

    io -> sim -> recon -> nav -> notebooks      (study serves all)

* ``studyutils.io``    data registry, real seabed grids, sonar file readers
* ``studyutils.sim``   terrain, AUV model, MBES sonar, datasets          (Sec. VII-A)
* ``studyutils.recon`` diffusion model, baselines, metrics               (Sec. IV, VII-B)
* ``studyutils.nav``   probabilistic terrain map, MPPI, path metrics     (Sec. V, VI)
* ``studyutils.study`` paths, presets, seeding, figures, rendering

Importing ``studyutils`` is cheap: nothing heavy is imported here.
"""

__version__ = "0.1.0"
