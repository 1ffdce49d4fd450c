"""The live tuning app: the viser panel and 3D scene, the worker thread that runs the pipeline,
the viser server and the headless browser that tests drive it with. It records through
:mod:`hazviz.viz.recording`, never the other way round.
"""
