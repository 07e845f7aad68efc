"""Training diagnostics on a validation split (paper sec. 5.4.1): what the regularisation reading
and multiresolution do to the learned model.

``python -m surgvision.bench.train [--rounds R] [--out DIR]`` trains on the first 300 LAPA
training frames (by frame number) and validates on the last 100, one model per configuration
(``reg`` = the text's intent, ``printed`` = Eq. 9 as typeset, ``noreg``; with and without
multiresolution), and prints the tool-centre KT (top-2 detections, Hungarian correspondence) and
the time per training stage. Needs ``lapa-sznitman-2012`` (``SURGVISION_DATA``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from surgvision.data import dataset
from surgvision.io.atomic import write_json
from surgvision.io.jsonfile import read_json
from surgvision.pose.evaluate import evaluate
from surgvision.pose.jobs import detect_job
from surgvision.pose.lapa import lapa_to_coco
from surgvision.pose.model import load_model
from surgvision.pose.train import TrainConfig, train

CONFIGS = {"reg+multires": {"regularisation": "intent", "multiresolution": True},
           "reg": {"regularisation": "intent", "multiresolution": False},
           "noreg+multires": {"regularisation": "none", "multiresolution": True},
           "printed+multires": {"regularisation": "printed", "multiresolution": True}}


def split(doc: dict, n_train: int) -> tuple[dict, dict]:
    """The first ``n_train`` frames (by id) and the rest, as two COCO documents."""
    ids = sorted(im["id"] for im in doc["images"])
    first = set(ids[:n_train])

    def part(keep):
        return {**doc, "images": [im for im in doc["images"] if keep(im["id"])],
                "annotations": [a for a in doc["annotations"] if keep(a["image_id"])]}

    return part(lambda i: i in first), part(lambda i: i not in first)


def run(out: Path, rounds: int = 3, n_train: int = 300, configs=None) -> dict:
    lapa = dataset("lapa-sznitman-2012")
    if lapa is None:
        raise SystemExit("lapa-sznitman-2012 not found (set SURGVISION_DATA)")
    out.mkdir(parents=True, exist_ok=True)
    tr, va = split(lapa_to_coco(lapa / "train.xml", lapa / "train"), n_train)
    write_json(out / "train.json", tr, indent=None)
    write_json(out / "val.json", va, indent=None)
    frames = [str(lapa / "train" / im["file_name"]) for im in va["images"]]
    results = {}
    for name, kw in (configs or CONFIGS).items():
        cfg = TrainConfig(rotation_range_deg=(270.0, 360.0), mining_rounds=rounds, **kw)
        t0 = time.perf_counter()
        rep = train(out / "train.json", lapa / "train", out / name, config=cfg, plots=True)
        t_train = time.perf_counter() - t0
        t0 = time.perf_counter()
        detect_job(load_model(out / name), frames, out / f"{name}.results.json", gt=out / "val.json", top=2)
        t_det = (time.perf_counter() - t0) / len(frames)
        ev = evaluate(out / "val.json", out / f"{name}.results.json")
        c = ev["keypoints"]["center"]["kt"]
        results[name] = {"end_effector_types": rep["end_effector_types"], "shaft_types": rep["shaft_types"],
                         "train_s": t_train, "times_s": rep["times_s"], "detect_s_per_frame": t_det,
                         "center_kt": c, "shaft_kplus2.0": ev.get("k_plus", {}).get("2.0")}
        print(f"{name:<18} {rep['end_effector_types']:>3} E / {rep['shaft_types']:>2} S types  "
              f"train {t_train:6.1f} s  detect {t_det:.2f} s/frame  centre KT@10 {100 * c['10']:5.1f} %  "
              f"@20 {100 * c['20']:5.1f} %  @30 {100 * c['30']:5.1f} %", flush=True)
        write_json(out / "diagnostics.json", results)
    return results


def overlap_sweep(out: Path, model: str = "reg+multires", overlaps=(0.1, 0.2, 0.3, 0.4, 0.5)) -> dict:
    """Centre KT@20 per tool on the validation split for each NMS overlap (top 2 per frame): how
    ``surgvision bench lapa``'s overlap was chosen without looking at the test frames."""
    lapa = dataset("lapa-sznitman-2012")
    frames = [str(lapa / "train" / im["file_name"]) for im in read_json(out / "val.json")["images"]]
    m = load_model(out / model)
    res = {}
    for ov in overlaps:
        detect_job(m, frames, out / f"{model}.overlap{ov}.json", gt=out / "val.json", top=2, overlap=ov)
        res[str(ov)] = evaluate(out / "val.json", out / f"{model}.overlap{ov}.json")["center_kt20_by_tool"]
        print(f"overlap {ov}: centre KT@20 by tool " + ", ".join(f"{k}: {100 * v:.1f} %" for k, v in res[str(ov)].items()),
              flush=True)
    return res


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="lapa-diagnostics", type=Path)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--only", nargs="*", choices=list(CONFIGS))
    p.add_argument("--overlaps", action="store_true",
                   help="instead: the NMS overlap sweep of an earlier run's reg+multires model in --out")
    a = p.parse_args(argv)
    if a.overlaps:
        overlap_sweep(a.out)
        return 0
    run(a.out, a.rounds, configs={k: CONFIGS[k] for k in a.only} if a.only else None)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
