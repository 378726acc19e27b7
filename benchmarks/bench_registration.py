"""Registration accuracy on towns never used in training or validation: the trained model, the same networks
untrained, and NCC, per town style.

Towns: seeds 3001-3006 (two per style, outside every seed of configs/train/default.yaml), the simulator's default
config (full default camera resolution) with one rendered frame a second, 60 s each: 366 frames. Each frame is
registered once (single frame, no tracking) with the search centred on a prior drawn around the ground truth
(uniform within 8 m, within 5 deg; seeded). Targets (issue 7): trained recall@1m >= 70 %, recall@3m >= 90 %,
yaw within 1 deg >= 80 %, and recall@1m at least 25 points above both baselines. Exits 1 when one is missed.

    python benchmarks/bench_registration.py [--model PATH] [--accumulate-s S] [--work runs/bench_registration]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geoloc.io.atomic import write_json_atomic  # noqa: E402
from geoloc.model.registration import default_model_path, load_model  # noqa: E402
from geoloc.train.cache import build_cache  # noqa: E402
from geoloc.train.data import TownSpec, TrainDataConfig, generate_towns  # noqa: E402
from geoloc.train.evaluate import evaluate_cached  # noqa: E402

TOWNS = [TownSpec(3001, "urban"), TownSpec(3002, "suburban"), TownSpec(3003, "rural"),
         TownSpec(3004, "urban"), TownSpec(3005, "suburban"), TownSpec(3006, "rural")]  # fmt: skip
TARGETS = {"recall_1m": 0.70, "recall_3m": 0.90, "recall_1deg": 0.80, "margin_1m_over_baselines": 0.25}


def main(argv: list[str] | None = None) -> int:
    here = Path(__file__).resolve().parent
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", default=None, help="model file (default: the shipped model)")
    p.add_argument("--work", default=str(here.parent / "runs" / "bench_registration"), help="drives and cache")
    p.add_argument("--out", default=str(here / "results" / "bench_registration.json"))
    p.add_argument("--duration-s", type=float, default=60.0, help="drive length per town")
    p.add_argument("--prior-offset-m", type=float, default=8.0)
    p.add_argument("--prior-offset-deg", type=float, default=5.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--methods", default="trained,untrained,ncc")
    p.add_argument("--accumulate-s", type=float, default=None, metavar="S",
                   help="accumulate the frames of the last S seconds (default: the model's own accumulate_s; "
                        "0: single frames)")  # fmt: skip
    p.add_argument(
        "--grid-size-px",
        type=int,
        default=None,
        metavar="G",
        help="another ground grid (the networks are convolutional; the aerial crop grows with it)",
    )
    p.add_argument(
        "--towns",
        default=None,
        metavar="SEED:STYLE,...",
        help="other evaluation towns (seeds >= 3000, never in a training config), e.g. 5001:urban,5002:rural",
    )
    args = p.parse_args(argv)

    towns = TOWNS
    if args.towns:
        towns = [TownSpec(int(t.split(":")[0]), t.split(":")[1]) for t in args.towns.split(",")]
        if any(t.seed < 3000 for t in towns):
            raise SystemExit("--towns: seeds below 3000 are training and validation seeds")
    t0 = time.perf_counter()
    data = TrainDataConfig(train=towns, val=[], duration_s=args.duration_s, sim_overrides=["render_every=10",
                           "preview=false"])  # fmt: skip
    drives_dirs = generate_towns(Path(args.work) / "towns", data, split="train")["train"]
    model, info = load_model(args.model)
    cfg = model.cfg if args.accumulate_s is None else replace(model.cfg, accumulate_s=args.accumulate_s)
    if args.grid_size_px is not None:
        margin_px = cfg.aerial_size_px - cfg.grid_size_px
        cfg = replace(cfg, grid_size_px=args.grid_size_px, aerial_size_px=args.grid_size_px + margin_px)
    drives = build_cache(drives_dirs, Path(args.work) / "cache", cfg, progress=False)
    t_data = time.perf_counter() - t0
    n_frames = sum(len(d.frames) for d in drives)
    styles = {d.name: d.name.split("_")[0] for d in drives}

    results: dict = {}
    for method in args.methods.split(","):
        t1 = time.perf_counter()
        if method == "trained":
            res = evaluate_cached(model, cfg, drives, n_frames, args.prior_offset_m, args.prior_offset_deg, args.seed)
        elif method == "untrained":
            untrained, _ = load_model("untrained", cfg)
            res = evaluate_cached(untrained, cfg, drives, n_frames, args.prior_offset_m, args.prior_offset_deg,
                                  args.seed)  # fmt: skip
        elif method == "ncc":
            res = evaluate_cached(None, cfg, drives, n_frames, args.prior_offset_m, args.prior_offset_deg, args.seed,
                                  method="ncc")  # fmt: skip
        else:
            raise SystemExit(f"unknown method {method!r}")
        style_of = np.array([styles[str(d)] for d in res.drive])
        results[method] = {"all": res.summary(), "wall_s": time.perf_counter() - t1}
        for style in ("urban", "suburban", "rural"):
            results[method][style] = res.summary(style_of == style)

    print(f"{n_frames} frames of {len(drives)} unseen towns, prior offset {args.prior_offset_m} m / "
          f"{args.prior_offset_deg} deg")  # fmt: skip
    cols = ("recall_1m", "recall_3m", "recall_1deg", "recall_3deg", "median_pos_err_m", "median_yaw_err_deg")
    print(f"{'method':10s} {'style':9s} " + " ".join(f"{c:>18s}" for c in cols))
    for method, per in results.items():
        for style in ("all", "urban", "suburban", "rural"):
            s = per[style]
            print(f"{method:10s} {style:9s} " + " ".join(f"{s.get(c, float('nan')):18.3f}" for c in cols))
    checks = {}
    if "trained" in results:
        tr = results["trained"]["all"]
        checks = {f"trained {k} >= {v}": tr[k] >= v for k, v in TARGETS.items() if k != "margin_1m_over_baselines"}
        bases = [results[m]["all"]["recall_1m"] for m in ("untrained", "ncc") if m in results]
        if bases:  # (not when only the trained model was run: --methods trained)
            margin = TARGETS["margin_1m_over_baselines"]
            checks["trained recall_1m >= baselines + 0.25"] = tr["recall_1m"] >= max(bases) + margin
    print()
    for k, v in checks.items():
        print(f"{k}: {'PASS' if v else 'FAIL'}")
    out = {
        "benchmark": "bench_registration",
        "towns": [{"seed": t.seed, "style": t.style} for t in towns],
        "frames": n_frames,
        "duration_s_per_town": args.duration_s,
        "prior_offset_m": args.prior_offset_m,
        "prior_offset_deg": args.prior_offset_deg,
        "seed": args.seed,
        "model": args.model or str(default_model_path().relative_to(Path(__file__).resolve().parents[1])),
        "model_info": info,
        "model_config": cfg.__dict__,
        "accumulate_s": cfg.accumulate_s,
        "data_and_cache_s": t_data,
        "results": results,
        "targets": TARGETS,
        "checks": checks,
    }
    write_json_atomic(args.out, out)
    return 0 if all(checks.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
