"""Batch work: in-process and on a 2-worker local Dask cluster give the same bytes; faults."""

import json
import os
import threading
import time

import numpy as np
import pytest

pytest.importorskip("dask.distributed", reason="the batch tests need the test extra (dask[distributed])")


@pytest.fixture(scope="module")
def cluster():
    from surgvision.batch import DaskExecutor

    ex = DaskExecutor(workers=2)
    yield ex
    ex.close()


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    from surgvision.sim.video import simulate_video

    root = tmp_path_factory.mktemp("frames")
    ann = simulate_video(root, 24, seed=4, smoke_every=0)
    return root, ann


@pytest.fixture(scope="module")
def model():
    from surgvision.sim.tool import hand_built_model

    return hand_built_model()


def test_detect_same_bytes_in_process_and_on_the_cluster(frames, model, cluster, tmp_path, monkeypatch):
    import surgvision.pose.jobs as jobs

    monkeypatch.setattr(jobs, "CHUNK", 4)  # 6 tasks over 2 workers
    root, ann = frames
    a = jobs.detect_job(model, [root], tmp_path / "a.json", gt=ann)
    b = jobs.detect_job(model, [root], tmp_path / "b.json", gt=ann, executor=cluster)
    assert a["frames"] == b["frames"] == 24 and not a["failures"]
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()
    assert not (tmp_path / "a.json.parts").exists()


def test_table_evaluate_same_result_on_the_cluster(cluster, tmp_path):
    from surgvision.mapping.jobs import evaluate_dataset
    from surgvision.sim.detector import get_profile
    from surgvision.sim.table_capture import simulate_dataset

    simulate_dataset(tmp_path / "d", 3, 6, get_profile("M2"), 5, executor=cluster)
    simulate_dataset(tmp_path / "e", 3, 6, get_profile("M2"), 5)
    for k in range(3):  # simulated on the cluster or here: the same captures
        assert (tmp_path / "d" / f"arr_{k:02d}" / "capture.json").read_bytes() == \
            (tmp_path / "e" / f"arr_{k:02d}" / "capture.json").read_bytes()
    _, doc_a = evaluate_dataset(tmp_path / "d")
    _, doc_b = evaluate_dataset(tmp_path / "d", executor=cluster)
    assert json.dumps(doc_a, sort_keys=True) == json.dumps(doc_b, sort_keys=True)


def test_corrupt_frame_is_reported_and_the_rest_done(frames, model, cluster, tmp_path):
    import shutil

    from surgvision.pose.jobs import detect_job

    root, _ = frames
    d = tmp_path / "f"
    d.mkdir()
    for p in sorted(root.glob("frame_00000[0-4].png")):
        shutil.copy(p, d / p.name)
    (d / "frame_000002.png").write_bytes(b"not a png")
    s = detect_job(model, [d], tmp_path / "r.json", executor=cluster)
    assert s["frames"] == 4 and len(s["failures"]) == 1 and "frame_000002.png" in s["failures"][0]
    doc = json.loads((tmp_path / "r.json").read_text())
    assert [im["file_name"] for im in doc["images"]] == [f"frame_00000{k}.png" for k in (0, 1, 3, 4)]


def _detect_and_kill_a_worker(jobs, model, root, ann, tmp_path, ex, only_worker: bool):
    """Run a detection job on ``ex`` and kill a worker once the first task is saved; the job must
    finish and give the bytes of an in-process run."""
    jobs.detect_job(model, [root], tmp_path / "ref.json", gt=ann)
    done = {}

    def run():
        try:
            done["s"] = jobs.detect_job(model, [root], tmp_path / "out.json", gt=ann, executor=ex)
        except BaseException as e:  # noqa: BLE001 - reported below
            done["error"] = e

    th = threading.Thread(target=run, daemon=True)  # a hung job must not keep pytest from exiting
    th.start()
    parts = tmp_path / "out.json.parts"
    t0 = time.time()
    while not list(parts.glob("task_*.json")) and time.time() - t0 < 60:
        time.sleep(0.05)
    victims = None if only_worker else [sorted(ex.client.scheduler_info()["workers"])[0]]
    try:
        ex.client.run(os._exit, 1, workers=victims)
    except Exception:  # the worker dies while answering: expected
        pass
    th.join(240)
    assert not th.is_alive() and "error" not in done, done.get("error")
    assert done["s"]["frames"] == 24
    assert (tmp_path / "out.json").read_bytes() == (tmp_path / "ref.json").read_bytes()


def test_a_killed_worker_does_not_stop_the_job(frames, model, tmp_path, monkeypatch, cluster):
    # the nanny restarts the killed worker; Dask reruns its lost tasks elsewhere
    import surgvision.pose.jobs as jobs

    monkeypatch.setattr(jobs, "CHUNK", 2)
    _detect_and_kill_a_worker(jobs, model, *frames, tmp_path, cluster, only_worker=False)


def test_the_only_worker_killed_the_model_is_scattered_again(frames, model, tmp_path, monkeypatch):
    # one worker: the scattered model dies with it and its tasks are cancelled (FutureCancelledError)
    import surgvision.pose.jobs as jobs
    from surgvision.batch import DaskExecutor

    monkeypatch.setattr(jobs, "CHUNK", 2)
    with DaskExecutor(workers=1) as ex:
        _detect_and_kill_a_worker(jobs, model, *frames, tmp_path, ex, only_worker=True)


def test_the_worker_holding_the_model_killed_the_model_is_scattered_again(frames, model, tmp_path, monkeypatch):
    # two workers, the ones that hold the scattered model die before any task ran: its dependants
    # are cancelled, the model is scattered again and they are resubmitted; same bytes as in-process.
    # Its own cluster: the shared one need not wait for the nannies to restart what this kills (one
    # CI run waited 120 s for the second and it never came)
    import surgvision.pose.jobs as jobs
    from surgvision.batch import DaskExecutor

    monkeypatch.setattr(jobs, "CHUNK", 4)
    root, ann = frames
    jobs.detect_job(model, [root], tmp_path / "ref.json", gt=ann)
    with DaskExecutor(workers=2) as cluster:
        real, scatters = cluster._scatter, []

        def scatter_then_kill_the_holder(shared):
            f = real(shared)
            scatters.append(f)
            if len(scatters) == 1:
                parts = f if isinstance(f, (list, tuple)) else [f]  # a tuple is scattered item by item
                holders = sorted({w for part in parts for w in cluster.client.who_has(part)[part.key]})
                try:
                    cluster.client.run(os._exit, 1, workers=holders)
                except Exception:  # the worker dies while answering: expected
                    pass
            return f

        monkeypatch.setattr(cluster, "_scatter", scatter_then_kill_the_holder)
        s = jobs.detect_job(model, [root], tmp_path / "out.json", gt=ann, executor=cluster)
    assert s["frames"] == 24 and not s["failures"]
    assert len(scatters) >= 2  # the lost model was scattered again
    assert (tmp_path / "out.json").read_bytes() == (tmp_path / "ref.json").read_bytes()


def test_interrupted_detection_resumes_without_duplicates(frames, model, tmp_path, monkeypatch):
    import surgvision.pose.jobs as jobs

    monkeypatch.setattr(jobs, "CHUNK", 4)
    root, ann = frames
    jobs.detect_job(model, [root], tmp_path / "ref.json", gt=ann)
    real, calls = jobs._detect_task, []

    def flaky(task, shared):
        calls.append(task.index)
        if len(calls) == 4:
            raise KeyboardInterrupt
        return real(task, shared)

    monkeypatch.setattr(jobs, "_detect_task", flaky)
    with pytest.raises(KeyboardInterrupt):
        jobs.detect_job(model, [root], tmp_path / "out.json", gt=ann)
    assert not (tmp_path / "out.json").exists()
    assert len(list((tmp_path / "out.json.parts").glob("task_*.json"))) == 3
    calls.clear()
    monkeypatch.setattr(jobs, "_detect_task", lambda t, s: (calls.append(t.index), real(t, s))[1])
    jobs.detect_job(model, [root], tmp_path / "out.json", gt=ann)
    assert calls == [3, 4, 5]  # only the tasks not finished before
    assert (tmp_path / "out.json").read_bytes() == (tmp_path / "ref.json").read_bytes()
    recs = json.loads((tmp_path / "out.json").read_text())
    assert len(recs) == len({r["image_id"] for r in recs}) == 24


def test_mining_on_the_cluster_learns_the_same_model(tmp_path, cluster):
    import cv2

    from surgvision.pose.train import TrainConfig, train
    from surgvision.sim.tool import simulate_tool_frames, tissue

    neg = tmp_path / "neg"
    neg.mkdir()
    rng = np.random.default_rng(5)
    for k in range(3):
        cv2.imwrite(str(neg / f"n{k}.png"), tissue((160, 200), rng))
    coco = simulate_tool_frames(tmp_path / "t", 16, seed=0)
    cfg = TrainConfig(mining_rounds=1, random_negatives=300, min_examples=3)
    train(coco, coco.parent, tmp_path / "a", negatives=neg, config=cfg, show_progress=False, plots=False)
    train(coco, coco.parent, tmp_path / "b", negatives=neg, config=cfg, show_progress=False, plots=False,
          executor=cluster)
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()


def test_asking_for_dask_without_it_is_a_clear_error(monkeypatch):
    import builtins

    from surgvision.batch import get_executor
    from surgvision.errors import InputError

    real = builtins.__import__

    def no_dask(name, *a, **k):
        if name.startswith("dask"):
            raise ImportError(name)
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_dask)
    with pytest.raises(InputError, match="optional extra"):
        get_executor(workers=2)
    assert get_executor().name == "in-process"
