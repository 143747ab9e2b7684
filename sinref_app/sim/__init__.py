"""Simulated robot cell and synthetic BOP data (pybullet, DIRECT mode, CPU TinyRenderer).

Modules (one job each):

- :mod:`~sinref_app.sim.objects`     object catalogue: YCB / LineMOD / pybullet_data meshes, BOP ids, models
- :mod:`~sinref_app.sim.render`      pinhole-exact pybullet rendering (rgb, z-depth, segmentation)
- :mod:`~sinref_app.sim.depth_noise` L515-like depth sensor model
- :mod:`~sinref_app.sim.scene`       table, board, objects and physics settling in a pybullet client
- :mod:`~sinref_app.sim.randomiser`  seeded scene layouts, placements, viewpoints, lights, textures
- :mod:`~sinref_app.sim.writer`      BOP dataset writer (models, scenes, refs.json, objects.json)
- :mod:`~sinref_app.sim.generate`    dataset generation driver (presets, workers, determinism)
- :mod:`~sinref_app.sim.benchmark`   generation speed and bench-preset statistics

World frame: z up, the table top is the plane z = 0, the robot base sits at the origin.
"""
