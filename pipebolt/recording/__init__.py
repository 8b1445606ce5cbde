"""Runs as MCAP files for Foxglove (docs/mcap.md): the topic contract and its schemas
(schemas.py), the recorded rows of a run (recorded.py), the arm's frames and the spiral scene
(scene.py), the messages shared with the live Foxglove sink (messages.py), writing one run's
file (record.py) in a child process off the control loop (worker.py), where the files live
(files.py), and building a file for a run that has none (cache.py)."""
