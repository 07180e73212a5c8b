"""lbmpc.campaign.store: the campaign's SQLite file."""

import json
import math
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from lbmpc.campaign.store import (
    SCHEMA_VERSION,
    STORE_FILENAME,
    CampaignStore,
    Column,
    DuplicateResultError,
    to_arrays,
)

DRAW_COLUMNS = [Column("mass", "REAL"), Column("seed", "INTEGER"), Column("scenario", "TEXT")]
RESULT_COLUMNS = [Column("rms", "REAL"), Column("crashed", "INTEGER"), Column("status", "TEXT"),
                  Column("order", "REAL")]  # an SQL keyword is a fine name


def make_store(folder, **kw):
    args = dict(spec_json=json.dumps({"n_draws": 3}), spec_hash="h1", meta={"lbmpc": "0.1.0"},
                draw_columns=DRAW_COLUMNS, result_columns=RESULT_COLUMNS)
    args.update(kw)
    return CampaignStore.create(folder, **args)


def draw(i, **kw):
    row = {"draw_id": i, "mass": 0.5 + i, "seed": 100 + i, "scenario": "step"}
    row.update(kw)
    return row


def result(i, controller="lbmpc", **kw):
    row = {"draw_id": i, "controller": controller, "rms": 0.1 * i, "crashed": False,
           "status": "ok", "order": 1.0}
    row.update(kw)
    return row


def contents(store):
    return store.draw_rows(), store.result_rows()


def test_round_trip_of_every_column_type(tmp_path):
    with make_store(tmp_path) as store:
        store.write(
            [draw(0, mass=np.float32(0.25), seed=np.int64(7), scenario="ünïcode ✓"),
             draw(1, mass=None, seed=None, scenario=None), draw(2, mass=math.inf, seed=True)],
            [result(0, rms=math.nan, crashed=True, status=None, order=2),
             result(0, "lqr", rms=np.float64(1.5), crashed=np.bool_(False)),
             result(1, rms=None, crashed=None, order=False), result(2, "lqr")],
        )
    with CampaignStore.open(tmp_path) as store:
        assert store.spec_json == json.dumps({"n_draws": 3}) and store.spec_hash == "h1"
        assert store.meta == {"lbmpc": "0.1.0"}
        assert [(c.name, c.sql_type) for c in store.columns("draws")] == [
            ("draw_id", "INTEGER"), ("mass", "REAL"), ("seed", "INTEGER"), ("scenario", "TEXT")]
        assert [c.name for c in store.columns("results")][:2] == ["draw_id", "controller"]
        d = store.draw_rows()
        assert d[0] == {"draw_id": 0, "mass": 0.25, "seed": 7, "scenario": "ünïcode ✓"}
        assert math.isnan(d[1]["mass"]) and d[1]["seed"] is None and d[1]["scenario"] is None
        assert d[2]["mass"] == math.inf and d[2]["seed"] == 1
        r = store.result_rows()
        assert [(x["draw_id"], x["controller"]) for x in r] == [(0, "lbmpc"), (0, "lqr"), (1, "lbmpc"),
                                                                (2, "lqr")]
        assert math.isnan(r[0]["rms"]) and r[0]["crashed"] == 1 and r[0]["status"] is None
        assert r[0]["order"] == 2.0 and isinstance(r[0]["order"], float)
        assert r[1]["rms"] == 1.5 and r[1]["crashed"] == 0
        assert math.isnan(r[2]["rms"]) and r[2]["crashed"] is None and r[2]["order"] == 0.0
        assert [x["draw_id"] for x in store.result_rows("lqr")] == [0, 2]
        assert store.controllers() == ["lbmpc", "lqr"]
        assert store.done() == {(0, "lbmpc"), (0, "lqr"), (1, "lbmpc"), (2, "lqr")}

        arrays = to_arrays(store.result_rows(), store.columns("results"))
        assert arrays["draw_id"].dtype == np.int64 and arrays["draw_id"].tolist() == [0, 0, 1, 2]
        assert arrays["rms"].dtype == np.float64 and np.isnan(arrays["rms"][[0, 2]]).all()
        assert arrays["crashed"].dtype == np.float64 and np.isnan(arrays["crashed"][2])  # a NULL
        assert arrays["controller"].tolist() == ["lbmpc", "lqr", "lbmpc", "lqr"]
        assert (arrays["controller"] == "lqr").sum() == 2
        store.update_meta({"finished": "yes"})
    with CampaignStore.open(tmp_path) as store:
        assert store.meta == {"lbmpc": "0.1.0", "finished": "yes"}
    assert sorted(p.name for p in tmp_path.iterdir()) == [STORE_FILENAME]  # close folded the WAL in


def test_bad_rows_are_rejected_and_change_nothing(tmp_path):
    with make_store(tmp_path) as store:
        store.write([draw(0)], [result(0)])
        before = contents(store)
        with pytest.raises(ValueError, match=r"draws\[1\]: unknown key\(s\) \['colour'\]"):
            store.write([draw(1), draw(2, colour="red")], [])
        with pytest.raises(ValueError, match=r"results\[0\]: missing key\(s\) \['rms'\]"):
            store.write([draw(1)], [{k: v for k, v in result(1).items() if k != "rms"}])
        with pytest.raises(TypeError, match=r"results\[0\]\['rms'\]: REAL column 'rms' takes"):
            store.write([draw(1)], [result(1, rms="fast")])
        with pytest.raises(TypeError, match="INTEGER column 'seed'"):
            store.write([draw(1, seed=1.5)], [])
        with pytest.raises(TypeError, match="TEXT column 'status'"):
            store.write([], [result(0, "x", status=3)])
        with pytest.raises(ValueError, match="must not be None"):
            store.write([], [result(0, controller=None)])
        with pytest.raises(ValueError, match="neither in draws nor stored"):
            store.write([draw(1)], [result(1), result(5)])
        with pytest.raises(ValueError, match="already stored with other values"):
            store.write([draw(0, mass=9.0)], [result(0, "lqr")])
        assert contents(store) == before
        store.write([draw(0)], [result(0, "lqr")])  # an identical draw is skipped
        assert store.done() == {(0, "lbmpc"), (0, "lqr")}


def test_duplicate_result_raises_and_rolls_back(tmp_path):
    with make_store(tmp_path) as store:
        store.write([draw(0)], [result(0)])
        before = contents(store)
        with pytest.raises(DuplicateResultError, match=r"\(0, 'lbmpc'\)") as info:
            store.write([draw(1)], [result(1), result(0)])
        assert info.value.keys == ((0, "lbmpc"),)
        assert contents(store) == before  # draw 1 went with the failed write
        with pytest.raises(DuplicateResultError, match="given twice"):
            store.write([draw(1)], [result(1), result(1)])
        assert contents(store) == before
        store.write([draw(1)], [result(1)])  # the store is usable afterwards
        assert store.done() == {(0, "lbmpc"), (1, "lbmpc")}


def test_interrupt_inside_a_write_rolls_it_back(tmp_path):
    class InterruptResults:
        """A connection that is interrupted (Ctrl-C) while inserting results."""

        def __init__(self, conn):
            self.conn = conn

        def executemany(self, sql, rows):
            if sql.startswith("INSERT INTO results"):
                raise KeyboardInterrupt
            return self.conn.executemany(sql, rows)

        def __getattr__(self, name):
            return getattr(self.conn, name)

    with make_store(tmp_path) as store:
        store.write([draw(0)], [result(0)])
        before = contents(store)
        real = store._conn
        store._conn = InterruptResults(real)
        with pytest.raises(KeyboardInterrupt):
            store.write([draw(1)], [result(1)])
        store._conn = real
        assert not real.in_transaction
        assert contents(store) == before
        store.write([draw(1)], [result(1)])
        assert len(store.done()) == 2


def test_create_refuses_an_existing_store_unless_overwrite(tmp_path):
    with make_store(tmp_path) as store:
        store.write([draw(0)], [result(0)])
    with pytest.raises(FileExistsError, match=r"resume.*overwrite"):
        make_store(tmp_path)
    for suffix in ("-wal", "-shm"):  # as a killed writer would leave them
        (tmp_path / (STORE_FILENAME + suffix)).write_bytes(b"stale")
    with make_store(tmp_path, overwrite=True, spec_hash="h2") as store:
        assert store.spec_hash == "h2" and store.done() == set() and store.draw_rows() == []
    assert sorted(p.name for p in tmp_path.iterdir()) == [STORE_FILENAME]
    with make_store(tmp_path / "new" / "deeper") as store:  # missing folders are made
        assert store.folder == tmp_path / "new" / "deeper"


def test_create_and_open_explain_bad_folders(tmp_path):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    with pytest.raises(NotADirectoryError, match="is not a folder"):
        make_store(a_file)
    with pytest.raises(NotADirectoryError, match="a_file is a file"):
        make_store(a_file / "sub")
    with pytest.raises(FileNotFoundError, match=r"no campaign store in .*missing \(no such folder\)"):
        CampaignStore.open(tmp_path / "missing")
    with pytest.raises(FileNotFoundError, match="no campaign store in"):
        CampaignStore.open(tmp_path)
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / STORE_FILENAME).write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(ValueError, match="is not a campaign store"):
        CampaignStore.open(junk)

    make_store(tmp_path / "old").close()
    with sqlite3.connect(tmp_path / "old" / STORE_FILENAME) as conn:
        conn.execute("UPDATE meta SET value = '0' WHERE key = 'schema_version'")
    conn.close()
    with pytest.raises(ValueError, match=f"schema version 0; this version of lbmpc reads {SCHEMA_VERSION}"):
        CampaignStore.open(tmp_path / "old")


def test_create_in_a_read_only_folder_is_a_permission_error(tmp_path, monkeypatch):
    locked = tmp_path / "locked"
    locked.mkdir()
    if os.geteuid() == 0:  # root writes anywhere: pretend
        monkeypatch.setattr("lbmpc.campaign.store.os.access", lambda path, mode: False)
    else:
        locked.chmod(0o500)
    try:
        with pytest.raises(PermissionError, match="is not writable"):
            make_store(locked)
    finally:
        locked.chmod(0o700)


def test_arguments_are_checked(tmp_path):
    with pytest.raises(ValueError, match="identifier"):
        Column("1st", "REAL")
    with pytest.raises(ValueError, match="sql_type of column 'x' must be one of"):
        Column("x", "BLOB")
    with pytest.raises(ValueError, match="reserved by SQLite"):
        Column("rowid", "INTEGER")
    assert Column("x", "text").sql_type == "TEXT"
    with pytest.raises(ValueError, match="key column the store adds itself"):
        make_store(tmp_path, draw_columns=[Column("draw_id", "INTEGER")])
    with pytest.raises(ValueError, match="'Rms' is given twice"):
        make_store(tmp_path, result_columns=[Column("rms", "REAL"), Column("Rms", "REAL")])
    with pytest.raises(ValueError, match="spec_json must be valid JSON"):
        make_store(tmp_path, spec_json="{nope")
    with pytest.raises(ValueError, match="meta key 'spec_hash' is reserved"):
        make_store(tmp_path, meta={"spec_hash": "x"})
    with pytest.raises(TypeError, match="draw_columns must hold Column"):
        make_store(tmp_path, draw_columns=["mass"])
    assert not (tmp_path / STORE_FILENAME).exists()  # nothing was created by a bad call
    store = make_store(tmp_path)
    store.close()
    store.close()
    with pytest.raises(ValueError, match="is closed"):
        store.done()
    with pytest.raises(ValueError, match="table must be one of"):
        CampaignStore.open(tmp_path).columns("meta")


# ----------------------------------------------------------------------------- crash safety

#: Shared by the test and the writer subprocess: batch k = 10 draws, 3 controllers each.
BATCHES_SRC = textwrap.dedent('''
    CONTROLLERS = ("lbmpc", "linear", "lqr")

    def make_batch(k):
        ids = range(10 * k, 10 * k + 10)
        draws = [{"draw_id": i, "mass": 0.5 + 1e-3 * i, "seed": i, "scenario": "s" * 200} for i in ids]
        results = [{"draw_id": i, "controller": c, "rms": i / 7.0, "crashed": i % 2 == 0,
                    "status": "ok" * 50, "order": float(j)}
                   for i in ids for j, c in enumerate(CONTROLLERS)]
        return draws, results
''')
N_BATCHES = 400

WRITER = BATCHES_SRC + textwrap.dedent('''
    import sys
    from lbmpc.campaign.store import CampaignStore

    store = CampaignStore.open(sys.argv[1])
    for k in range(int(sys.argv[2])):
        store.write(*make_batch(k))
        print(k, flush=True)
''')


def batches_namespace():
    ns = {}
    exec(BATCHES_SRC, ns)
    return ns


@pytest.mark.parametrize("kill_after", [5, 60])
def test_sigkill_mid_run_loses_at_most_the_batch_being_written(tmp_path, kill_after):
    ns = batches_namespace()
    make_store(tmp_path).close()
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(tmp_path), str(N_BATCHES)],
                            stdout=subprocess.PIPE, text=True)
    try:
        committed = -1
        while committed < kill_after:
            line = proc.stdout.readline()
            assert line, "the writer ended early"
            committed = int(line)
        proc.send_signal(signal.SIGKILL)  # most likely inside the next write
    finally:
        proc.kill()
        proc.wait()
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL

    with CampaignStore.open(tmp_path) as store:
        assert store._db().execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        done = store.done()
        n = len(store.draw_rows())
        assert n % 10 == 0 and len(done) == 3 * n  # whole batches only
        k_done = n // 10
        assert committed + 1 <= k_done < N_BATCHES  # every commit reported is there
        expected = [ns["make_batch"](k) for k in range(k_done)]
        assert store.draw_rows() == [d for draws, _ in expected for d in draws]  # exactly a prefix
        assert done == {(r["draw_id"], r["controller"]) for _, results in expected for r in results}
        # Resume: write what is missing, skipping what is done.
        for k in range(k_done, N_BATCHES):
            draws, results = ns["make_batch"](k)
            store.write(draws, [r for r in results if (r["draw_id"], r["controller"]) not in done])
        total = store._db().execute("SELECT COUNT(*), COUNT(DISTINCT draw_id) FROM results").fetchone()
        assert total == (3 * 10 * N_BATCHES, 10 * N_BATCHES)
        assert len(store.done()) == 3 * 10 * N_BATCHES
