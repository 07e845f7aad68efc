"""The video half of ``surgvision demo``: synthetic tool video -> learn a small model -> detect on
held-out frames -> the paper's metrics and plots."""

from __future__ import annotations

from pathlib import Path

from surgvision.io.atomic import write_json
from surgvision.pose.evaluate import evaluate, plot_curves
from surgvision.pose.jobs import detect_job
from surgvision.pose.model import load_model
from surgvision.pose.train import TrainConfig, train
from surgvision.sim.video import simulate_video


def video_demo(out, train_frames: int = 150, test_frames: int = 60, seed: int = 0, say=print) -> dict:
    """Run the pipeline into ``out``; returns the evaluation summary."""
    out = Path(out)
    say(f"simulating {train_frames} training and {test_frames} test frames of tool video (seeds {seed}, {seed + 1}) ...")
    tr = simulate_video(out / "train", train_frames, seed)
    te = simulate_video(out / "test", test_frames, seed + 1)
    say("learning a model (one mining round on scikit-image's sample images) ...")
    rep = train(tr, tr.parent, out / "model", config=TrainConfig(mining_rounds=1, random_negatives=2000, seed=seed))
    say(f"  {rep['end_effector_types']} end-effector and {rep['shaft_types']} shaft types, "
        f"{sum(rep['times_s'].values()):.0f} s; templates in {out / 'model.run' / 'templates.png'}")
    say("detecting on the held-out frames ...")
    frames = sorted(str(p) for p in te.parent.glob("frame_*.png"))
    detect_job(load_model(out / "model"), frames, out / "results.json", gt=te, plot_dir=out / "overlays")
    doc = evaluate(te, out / "results.json")
    write_json(out / "metrics.json", doc)
    plot_curves(doc, out / "recall.png")
    for k, v in doc["summary"].items():
        say(f"  {k:<16} {100 * v:5.1f} %")
    return doc["summary"]
