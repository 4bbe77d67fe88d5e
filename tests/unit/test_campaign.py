"""Benchmark campaigns on a real Dask LocalCluster, with fake flights injected through the task seam.

Every job gets a row; a task that raises is retried once, then recorded; a worker that dies mid-task
is recorded; a starved flight is flown again; ``--resume`` flies only what is missing; set-up
problems end in one line. The fakes (tests/support/campaign_fakes.py) run on the workers.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from bench.campaign import Campaign, ClusterSpec, Progress, TaskFailure, WorkerMismatch, default_workers, open_cluster
from bench.campaign.cluster import local_cluster
from bench.campaign.probe import identity, mismatches
from bench.runlog import Job, RunLog, pending
from tests.support.campaign_fakes import fake_fly
from uavdc.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]
MISSION = load_mission(ROOT / "missions" / "paper-no-jamming.json")
SPEEDUP = 5.0


@pytest.fixture(scope="module")
def client() -> Iterator[Any]:
    """Two single-threaded worker processes, a worker death retried once, as the CLI sets them up."""
    from distributed import Client

    with local_cluster(2, timeout_s=60, dashboard_address=":0") as cluster, \
            Client(cluster, set_as_default=False) as c:
        c.wait_for_workers(2, timeout=60)
        yield c


def jobs(tmp: Path, behaviours: dict[str, str]) -> list[Job]:
    return [Job(key=k, mission=MISSION, out=tmp / "records" / k, meta={"behaviour": b}) for k, b in behaviours.items()]


def test_every_job_gets_a_row_whatever_happens_to_its_task(client: Any, tmp_path: Path) -> None:
    behaviours = {"ok1": "ok", "ok2": "ok", "flaky": "raise_once", "broken": "raise", "killer": "die",
                  "starved": "starve_once"}
    log = RunLog(tmp_path / "raw" / "x.jsonl")
    stream = io.StringIO()
    progress = Progress(len(behaviours), stream, tty=False)
    again = lambda r: r.get("summary") is None or r["summary"]["setpoint_interval_ms"]["p99"] > 6.0  # noqa: E731
    rows = Campaign(client, speedup=SPEEDUP, progress=progress, fly=fake_fly, again=again).run(
        jobs(tmp_path, behaviours), log)
    by_key = {r["key"]: r for r in rows}
    assert sorted(by_key) == sorted(behaviours)
    assert {r["key"] for r in log.rows()} == set(behaviours)  # every row is in the raw log too
    for k in ("ok1", "ok2"):
        r = by_key[k]
        assert r["summary"]["completed"] and r["error"] is None and "failure" not in r
        assert (Path(r["out"]) / "flown").read_text().count("\n") == 1
        assert json.loads((Path(r["out"]) / "mission.json").read_text())["name"] == MISSION.name  # shipped JSON
        assert r["meta"] == {"behaviour": "ok"} and r["setpoint_hz"] == MISSION.planner.setpoint_hz
    # Raised once: flown again and fine; the first error is kept.
    assert by_key["flaky"]["summary"] is not None and "cannot fly flaky" in by_key["flaky"]["task_errors"][0]
    # Raised twice: a failure row with both errors.
    broken = by_key["broken"]
    assert broken["summary"] is None and broken["failure"] == TaskFailure.TASK_ERROR
    assert len(broken["task_errors"]) == 2 and "cannot fly broken" in broken["error"]
    # Its worker died (twice, on two workers): a failure row, and the campaign went on.
    killer = by_key["killer"]
    assert killer["summary"] is None and killer["failure"] == TaskFailure.WORKER_DIED
    assert "worker died" in killer["error"]
    # Starved: flown again, the starved row kept in previous.
    starved = by_key["starved"]
    assert starved["summary"]["setpoint_interval_ms"]["p99"] < 6.0
    assert starved["previous"][0]["summary"]["setpoint_interval_ms"]["p99"] > 6.0
    assert (Path(starved["out"]) / "flown").read_text().count("\n") == 2
    text = stream.getvalue()
    assert "[6/6]" in text and "re-flown" in text and "eta" in text


def test_resume_flies_only_what_is_missing(client: Any, tmp_path: Path) -> None:
    log = RunLog(tmp_path / "raw" / "x.jsonl")
    all_jobs = jobs(tmp_path, {"a": "ok", "b": "ok", "c": "ok"})
    todo, before = pending(all_jobs[:2], log, resume=False)
    Campaign(client, speedup=SPEEDUP, fly=fake_fly).run(todo, log, before=before)
    todo, before = pending(all_jobs, log, resume=True)
    assert [j.key for j in todo] == ["c"]
    rows = Campaign(client, speedup=SPEEDUP, fly=fake_fly).run(todo, log, before=before)
    assert [r["key"] for r in rows] == ["c"]
    assert sorted(r["key"] for r in log.rows()) == ["a", "b", "c"]
    for k in "abc":  # each flown exactly once
        assert (tmp_path / "records" / k / "flown").read_text().count("\n") == 1


def test_robustness_report_has_one_scenario_entry_each_with_its_outcome(client: Any, tmp_path: Path) -> None:
    from bench.robustness import Outcome, make_jobs, report

    robust = make_jobs(["cfc"], 3, tmp_path / "records")
    # The second scenario's flight brings half the data of each SN; the others all of it.
    robust[1] = dataclasses.replace(robust[1], meta={**robust[1].meta, "behaviour": "short"})
    log = RunLog(tmp_path / "raw" / "robustness.jsonl")
    Campaign(client, speedup=SPEEDUP, fly=fake_fly).run(robust, log)
    report(log.rows(), config={"scenarios": 3, "speedup": SPEEDUP}, out=tmp_path / "out")
    doc = json.loads((tmp_path / "out" / "robustness.json").read_text())
    assert [e["scenario"] for e in doc["scenarios"]] == [j.meta["scenario"] for j in robust]
    for i, e in enumerate(doc["scenarios"]):
        short = i == 1 and any(e["expected"].values())
        assert e["outcome"] == {"cfc": Outcome.FAILURE if short else Outcome.SUCCESS}
        assert e["flights"]["cfc"]["record"] and e["flights"]["cfc"]["timing"]["within_limits"]
    assert (tmp_path / "out" / "robustness.md").exists()


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_unreachable_scheduler_is_one_line_and_exit_2(tmp_path: Path) -> None:
    port = _closed_port()
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "bench.robustness", "--scenarios", "1", "--planners", "cfc",
                           "--scheduler", f"tcp://127.0.0.1:{port}", "--connect-timeout", "3", "--out",
                           str(tmp_path)], capture_output=True, text=True, timeout=120, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert f"no Dask scheduler at tcp://127.0.0.1:{port} answered within 3 s" in lines[0]
    assert time.monotonic() - t0 < 60  # the timeout plus start-up, not a hang
    assert not (tmp_path / "robustness.json").exists()


def _worker(addr: str, pythonpath: str, cwd: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", addr, "--no-nanny", "--nthreads",
                             "1", "--no-dashboard"], cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ, "PYTHONPATH": pythonpath})


def test_workers_without_the_package_or_with_another_version_are_named(tmp_path: Path) -> None:
    import logging

    from distributed import Client, LocalCluster

    other = tmp_path / "other"  # a companion of another version, the rest of this checkout
    (other / "companion").mkdir(parents=True)
    (other / "companion" / "__init__.py").write_text('__version__ = "0.0.1"\n')
    lacking = tmp_path / "lacking"  # a bench without the campaign code
    (lacking / "bench").mkdir(parents=True)
    (lacking / "bench" / "__init__.py").write_text("")
    with LocalCluster(n_workers=0, processes=True, dashboard_address=":0", silence_logs=logging.CRITICAL) as cl:
        procs = [_worker(cl.scheduler_address, f"{other}{os.pathsep}{ROOT}", tmp_path),
                 _worker(cl.scheduler_address, f"{lacking}{os.pathsep}{ROOT}", tmp_path)]
        try:
            with Client(cl.scheduler_address, set_as_default=False) as c:
                c.wait_for_workers(2, timeout=90)
            with pytest.raises(WorkerMismatch) as err, \
                    open_cluster(ClusterSpec(scheduler=cl.scheduler_address, timeout_s=60), speedup=SPEEDUP):
                pass
        finally:
            for p in procs:
                p.terminate()
                p.wait(timeout=30)
    text = str(err.value)
    assert "\n" not in text and "2 of 2 worker(s) cannot fly this campaign" in text, text
    assert "runs uavdc 0.0.1 (here uavdc 0.1.0)" in text
    assert "lacks the package (No module named 'bench.campaign')" in text
    assert err.value.exit_code == 2


def test_mismatches_in_words() -> None:
    here = identity()
    assert mismatches(here, {"w1": dict(here)}) == []
    edited = {**here, "code": "0" * 16}
    assert "with other sources" in mismatches(here, {"w1": edited})[0]
    assert "runs python 3.0" in mismatches(here, {"w1": {**here, "python": "3.0"}})[0]


def test_default_workers_keeps_two_cores_per_flight(monkeypatch: pytest.MonkeyPatch) -> None:
    import bench.campaign.cluster as cluster

    monkeypatch.setattr(cluster, "usable_cores", lambda: 8)
    monkeypatch.setattr(os, "getloadavg", lambda: (2.2, 0.0, 0.0))
    assert default_workers(5.0)[0] == 3  # 5.8 idle cores, two cores per flight at speed-up 5
    assert default_workers(10.0)[0] == 1  # four cores per flight at speed-up 10
    monkeypatch.setattr(cluster, "usable_cores", lambda: 2)
    monkeypatch.setattr(os, "getloadavg", lambda: (0.3, 0.0, 0.0))
    assert default_workers(5.0)[0] == 1  # a quiet 2-core machine flies one at a time
    monkeypatch.setattr(os, "getloadavg", lambda: (9.0, 0.0, 0.0))
    n, why = default_workers(5.0)
    assert n == 1 and "load 9.0" in why  # a busy machine still flies, one at a time


def test_progress_on_a_terminal_redraws_one_line() -> None:
    s = io.StringIO()
    p = Progress(3, s, tty=True)
    p.start()
    p.flight("a: success", failed=False)
    p.flight("b: FAIL: clearance violated", failed=True)
    out = s.getvalue()
    assert out.count("\n") == 1 and "b: FAIL" in out  # only the failure stays as a line
    assert out.rstrip().endswith("eta 0:00:00") or "2/3 flights, 1 failed" in out.split("\r")[-1]
    assert "[################........]" in out


def test_soak_rows_are_built_on_the_worker_and_a_lost_flight_is_no_verdict(client: Any, tmp_path: Path) -> None:
    from bench.soak import finish_row, jobs_of, needs_refly, soak_table

    soak_jobs = jobs_of([0, 1], tmp_path / "records", keep_all=True)
    soak_jobs[1] = dataclasses.replace(soak_jobs[1], meta={**soak_jobs[1].meta, "behaviour": "raise"})
    log = RunLog(tmp_path / "soak.jsonl")
    rows = Campaign(client, speedup=SPEEDUP, fly=fake_fly, finish=finish_row, again=needs_refly).run(soak_jobs, log)
    by_seed = {r["seed"]: r for r in rows}
    assert sorted(by_seed) == [0, 1] and all(r["autopilot"] in ("px4", "ardupilot") for r in rows)
    # The fake leaves no tlog: the row says the record is unreadable, as it would for a damaged one.
    assert "no flight.tlog" in str(by_seed[0]["error"]) and "failure" not in by_seed[0]
    assert by_seed[1]["failure"] == TaskFailure.TASK_ERROR
    doc = soak_table(rows, speedup=SPEEDUP)
    assert doc["verdicts"].get("error") == 1  # not "unsafe": the cluster, not the companion, lost it


def test_a_task_the_scheduler_runs_again_after_its_worker_died_is_not_flown_twice(tmp_path: Path) -> None:
    """Dask recomputes a finished task whose result was lost with its worker; the flight must not be repeated
    (it would cost a flight and overwrite the record the row was made from). A new submission flies again."""
    from bench.campaign.task import FlightTask, run_task

    task = FlightTask(key="once", mission_json=MISSION.model_dump_json(), out=str(tmp_path / "once"), speedup=SPEEDUP,
                      autopilot="px4", setpoint_hz=50.0, meta={"behaviour": "ok"})
    first = dataclasses.replace(task, attempt="a1")
    row = run_task(first, fake_fly)
    again = run_task(first, fake_fly)  # the same submission, recomputed
    assert again["summary"] == row["summary"] and again["out"] == row["out"]
    flown = Path(row["out"]) / "flown"
    assert flown.read_text().count("\n") == 1
    run_task(dataclasses.replace(task, attempt="a2"), fake_fly)  # flown again on purpose
    assert flown.read_text().count("\n") == 2
