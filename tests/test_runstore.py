"""RunStore: rows created at start and completed at finish, crash recovery, two connections."""

import pytest

from pipebolt.runstore import RunStore


def test_create_finish_read(tmp_path):
    with RunStore(tmp_path / "runs.sqlite", owner=True) as store:
        run_id = store.create_run({"seed": 3})
        assert store.get_run(run_id)["state"] == "running"
        assert store.telemetry_csv(run_id) is None
        store.finish_run(run_id, "finished", "ok", True, {"seed": 3, "turns": 1.0}, b"t,phase\n")
        run = store.get_run(run_id)
        assert run["state"] == "finished" and run["success"] is True and run["result"] == "ok"
        assert run["summary"]["turns"] == 1.0 and run["has_telemetry"]
        assert store.telemetry_csv(run_id) == b"t,phase\n"
        assert [r["id"] for r in store.list_runs()] == [run_id]
        assert store.get_run(999) is None and store.telemetry_csv(999) is None
        with pytest.raises(ValueError, match="finished run is one of"):
            store.finish_run(run_id, "running", "", False, {}, None)


def test_crash_leaves_running_rows_interrupted_for_the_owner_only(tmp_path):
    db = tmp_path / "runs.sqlite"
    crashed = RunStore(db, owner=True)
    run_id = crashed.create_run()
    # no finish_run, no close: the controller died here
    reader = RunStore(db)  # the server: never marks a live run interrupted
    assert reader.get_run(run_id)["state"] == "running"
    owner = RunStore(db, owner=True)
    assert owner.recovered == 1
    run = reader.get_run(run_id)
    assert run["state"] == "interrupted" and run["success"] is False and run["finished_at"]
    for s in (crashed, reader, owner):
        s.close()


def test_reader_sees_writer_rows_in_wal_mode(tmp_path):
    db = tmp_path / "runs.sqlite"
    with RunStore(db, owner=True) as writer, RunStore(db) as reader:
        ids = [writer.create_run() for _ in range(3)]
        assert [r["id"] for r in reader.list_runs()] == ids[::-1]  # newest first
        mode = reader._db.execute("PRAGMA journal_mode").fetchone()[0]
        assert mode == "wal"


def test_a_crashed_run_keeps_the_telemetry_checkpointed_before_the_crash(tmp_path):
    db = tmp_path / "runs.sqlite"
    crashed = RunStore(db, owner=True)
    run_id = crashed.create_run()
    partial = crashed.partial_path(run_id)
    partial.parent.mkdir(parents=True)
    partial.write_bytes(b"t,phase,fx\n0.010,approach,0.1\n")  # what the session appended
    owner = RunStore(db, owner=True)  # the controller restarted after the crash
    assert owner.get_run(run_id)["state"] == "interrupted"
    assert owner.telemetry_csv(run_id) == b"t,phase,fx\n0.010,approach,0.1\n"
    assert not partial.exists()
    for s in (crashed, owner):
        s.close()
