"""`pipebolt replay RUN_ID|FILE` (docs/replay.md; the command is pipebolt/replay_cmd.py): a
recorded run read into one in-memory track (load.py, track.py), played on a clock with speed
and seek (player.py), drawn by the live view's own scene and plots (view.py)."""
