"""studyutils: the library behind the sonar scene-reconstruction study notebooks.

Sub-packages follow the paper's parts and data flows one way::

    io -> sim -> recon -> nav -> bench, cli -> notebooks      (study serves all, imports none of them)

* ``studyutils.io``    data registry, real seabed grids, sonar file readers (one per format),
                       frames in and out of the ``reconstruct`` command
* ``studyutils.sim``   terrain, vehicle model and autopilot, MBES sonar, datasets   (Sec. VII-A)
* ``studyutils.recon`` diffusion model, survey reconstruction, training loop, baselines, metrics
                                                                                    (Sec. IV, VII-B)
* ``studyutils.nav``   occupancy and elevation layers, the terrain map, map statistics, MPPI,
                       path metrics                                                 (Sec. V, VI)
* ``studyutils.bench`` the runtime benchmarks of Table IV (above what they measure)
* ``studyutils.study`` paths, presets, seeding, statistics, figures, rendering, claims

Importing ``studyutils`` is cheap: nothing heavy is imported here.
"""

__version__ = "0.1.0"
