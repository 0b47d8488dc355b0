"""Speed and size of the network plugins: inference per keyframe and training steps per second.

For the working resolution (default 256x192, 7 sources) it times, side by side in one run:
``completer=spa`` alone, ``mvs=simplerecon``, ``mvs=spa`` (with the completion prior and
features), completion + ``spa`` together (BatchNorm folded into the convolutions, unfolded
beside it, and folded and traced as the plugins run them with their default ``jit=true``) (the paper's 138 ms on an RTX 3070 at 512x384;
the CPU target here is 150 ms), plane sweep as the classical peer, the photometric check that
``mvs=spa_checked`` adds (its band sweep), SPA with the full-size fine stage of
``+model=spa_fine_full`` (issue 24, lever 1), and one training step of
each stage (batch 4, 3 training sources, as the CPU runs train), the training campaign's joint step
of SPA and its fine stage among them. Parameter counts too.
Networks are built with freshly initialised weights (speed does not depend on them).

    python benchmarks/networks.py [--out DIR] [--height 192] [--width 256] [--repeats 5] [--quick]

Writes ``networks.json`` and ``networks.md`` (``networks_quick.*`` with ``--quick``).
"""
from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import torch
from bench_common import header, write_results


def _time(fn, repeats: int) -> dict:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return {"median_ms": round(statistics.median(times), 1), "min_ms": round(min(times), 1), "runs": repeats}


def _params(module: torch.nn.Module) -> int:
    return int(sum(p.numel() for p in module.parameters()))


FINE_ROW = "completer=spa + mvs=spa with the full-size fine stage (+model=spa_fine_full)"
TRACED_ROW = "completer=spa + mvs=spa, traced (jit=true, as the plugins run them)"
TRACED_FINE_ROW = FINE_ROW + ", traced"
JOINT_ROW = "spa with the full-size fine stage, trained together (the training campaign's step)"


def fine_stage_settings() -> dict:
    """The ``MVSNetConfig`` fields that ``conf/model/spa_fine_full.yaml`` sets (the fine stage)."""
    import yaml

    preset = yaml.safe_load((Path(__file__).resolve().parents[1] / "conf" / "model" / "spa_fine_full.yaml").read_text())
    return {k: v for k, v in preset.items() if k.startswith("fine_")}


def run(height: int, width: int, sources: int, repeats: int, device: str) -> dict:
    from smapkit_plugins.networks.blocks import folded_for_inference
    from smapkit_plugins.networks.completion import CompletionNet
    from smapkit_plugins.networks.losses import completion_loss, mvs_loss
    from smapkit_plugins.networks.mvs import MVSNet, MVSNetConfig
    from smapkit_plugins.mvs.planesweep import PlaneSweep, PlaneSweepConfig
    from smapkit.core.types import DepthPrior, Keyframe, KeyframeWindow, Observations, PinholeCamera
    from smapkit_plugins.networks.plugins import SpaMVSConfig, refining_sweep
    from smapkit_plugins.networks.traced import TracedForInference

    dev = torch.device(device)
    torch.manual_seed(0)
    completion = CompletionNet().eval().to(dev)
    chans = completion.feature_channels
    spa = dict(volume="prior", fuse="decoder", prior_residual=True, prior_feature_channels=chans)
    nets = {"simplerecon": MVSNet(MVSNetConfig()).eval().to(dev),
            "spa": MVSNet(MVSNetConfig(**spa)).eval().to(dev)}
    fine = MVSNet(MVSNetConfig(**spa, **fine_stage_settings())).eval().to(dev)
    v = 1 + sources
    images = torch.rand(1, v, 3, height, width, device=dev)
    K = torch.eye(4, device=dev)[None]
    K[0, 0, 0] = K[0, 1, 1] = 0.61 * width
    K[0, 0, 2], K[0, 1, 2] = (width - 1) / 2, (height - 1) / 2
    poses = torch.eye(4, device=dev).repeat(1, v, 1, 1)
    poses[0, :, 0, 3] = torch.linspace(0, 0.4, v, device=dev)
    sparse = torch.zeros(1, 1, height, width, device=dev)
    idx = torch.randperm(height * width)[:250]
    sparse.view(-1)[idx] = 1.0 + 3.0 * torch.rand(250, device=dev)
    rows = {}
    # the plugins run copies with BatchNorm folded into the convolutions; the unfolded pair is the peer
    fast_completion = folded_for_inference(completion)
    fast = {name: folded_for_inference(net) for name, net in nets.items()}
    fast_fine = folded_for_inference(fine)
    with torch.no_grad():
        prior = fast_completion(images[:, 0], sparse)
        rows["completer=spa"] = _time(lambda: fast_completion(images[:, 0], sparse), repeats)
        rows["mvs=simplerecon"] = _time(lambda: fast["simplerecon"](images, K, poses), repeats)
        rows["mvs=spa"] = _time(lambda: fast["spa"](images, K, poses, prior.depth_b1hw, prior.features), repeats)

        def both(c=fast_completion, spa=fast["spa"]):
            p = c(images[:, 0], sparse)
            spa(images, K, poses, p.depth_b1hw, p.features)
        rows["completer=spa + mvs=spa"] = _time(both, repeats)
        rows["completer=spa + mvs=spa, BatchNorm not folded"] = _time(
            lambda: both(completion, nets["spa"]), repeats)
        rows[FINE_ROW] = _time(lambda: both(fast_completion, fast_fine), repeats)
        traced = [TracedForInference(m) for m in (fast_completion, fast["spa"], fast_fine)]
        for _ in range(2):      # a trace is made at a signature's second call
            both(traced[0], traced[1])
            both(traced[0], traced[2])
        rows[TRACED_ROW] = _time(lambda: both(traced[0], traced[1]), repeats)
        rows[TRACED_FINE_ROW] = _time(lambda: both(traced[0], traced[2]), repeats)
    # plane sweep through its plugin, on keyframes of the same size (CPU reference peer)
    cam = PinholeCamera(width, height, 0.61 * width, 0.61 * width, (width - 1) / 2, (height - 1) / 2)
    rng = np.random.default_rng(0)
    kfs = []
    for i in range(v):
        pose = np.eye(4)
        pose[0, 3] = 0.4 * i / max(1, v - 1)
        kfs.append(Keyframe(i, i, i, rng.integers(0, 255, (height, width, 3), dtype=np.uint8), cam, pose,
                            Observations.empty()))
    window = KeyframeWindow(kfs[0], tuple(kfs[1:]))
    ps = PlaneSweep(PlaneSweepConfig(width=width, height=height))
    rows["mvs=planesweep"] = _time(lambda: ps.predict(window), max(2, repeats // 2))
    # mvs=spa_checked's photometric check: the same sweep in a band around a depth (the default's settings)
    check = refining_sweep(SpaMVSConfig().sweep, width, height, sources, device)
    around = DepthPrior(depth=np.full((height, width), 2.0, np.float32))
    rows["photometric check of mvs=spa_checked (band sweep)"] = _time(lambda: check.predict(window, around),
                                                                      max(2, repeats // 2))

    # training steps (batch 4, 3 sources), as the CPU runs train
    b, s_train = 4, min(3, sources)
    tb = {"images": torch.rand(b, 1 + s_train, 3, height, width, device=dev),
          "depth": 1.0 + 3.0 * torch.rand(b, 1 + s_train, 1, height, width, device=dev),
          "K": K.repeat(b, 1, 1), "world_T_cam": poses[:, :1 + s_train].repeat(b, 1, 1, 1),
          "sparse": sparse.repeat(b, 1, 1, 1)}
    train_rows = {}
    comp_t = CompletionNet().to(dev).train()
    train_rows["completion (stage 1)"] = _time(lambda: completion_loss(
        comp_t(tb["images"][:, 0], tb["sparse"]).depth_b1hw, tb["depth"][:, 0], tb["images"][:, 0])["loss"].backward(),
        max(2, repeats // 2))
    # the two stage-2 networks, then the training campaign's step: SPA and its full-size fine stage together
    trained = {"simplerecon": nets["simplerecon"], "spa (stage 2)": nets["spa"], JOINT_ROW: fine}
    for name, net in trained.items():
        net.train()

        def step(net=net, name=name):
            if name != "simplerecon":
                with torch.no_grad():
                    p = completion(tb["images"][:, 0], tb["sparse"])
                out = net(tb["images"], tb["K"], tb["world_T_cam"], p.depth_b1hw, p.features)
            else:
                out = net(tb["images"], tb["K"], tb["world_T_cam"])
            mvs_loss(out.depths, tb["depth"][:, 0], tb["K"], tb["depth"][:, 1:], tb["world_T_cam"])["loss"].backward()
        train_rows[name] = _time(step, max(2, repeats // 2))
    for r in train_rows.values():
        r["steps_per_s"] = round(1e3 / r["median_ms"], 3)
    return {"inference": rows, "training_batch4": train_rows,
            "parameters": {"completion": _params(completion), "simplerecon": _params(nets["simplerecon"]),
                           "spa": _params(nets["spa"]), "spa fine stage (full size)": _params(fine.fine)}}


def markdown(res: dict) -> str:
    m = res["machine"]
    lines = ["# Network speed", "", f"Command: `{res['command']}`  ", f"Date: {res['date']}, commit {res['commit']}  ",
             f"Machine: {m['cpus']} CPUs ({m['processor'] or m['platform']}), torch {m['torch']} with "
             f"{m['threads']} threads, device {res['device']}{' (' + m['cuda'] + ')' if m['cuda'] else ''}; "
             f"1-minute load average {m['load_average_1min']} (other jobs slow every number).", "",
             f"Working resolution {res['width']}x{res['height']}, {res['sources']} sources, 64 hypotheses.", "",
             "| inference per keyframe | median ms | min ms |", "|---|---|---|"]
    for k, r in res["inference"].items():
        lines.append(f"| {k} | {r['median_ms']} | {r['min_ms']} |")
    both = res["inference"][TRACED_ROW]["median_ms"]
    check = res["inference"]["photometric check of mvs=spa_checked (band sweep)"]["median_ms"]
    lines += ["", f"Target: completion + SPA (traced, as the plugins run them) at most 150 ms per keyframe on this CPU: "
              f"{'met' if both <= 150 else 'NOT met'} ({both} ms). The default run's MVS "
              f"(mvs=spa_checked) adds its photometric check: {round(both + check, 1)} ms in all. "
              f"With the full-size fine stage: {res['inference'][TRACED_FINE_ROW]['median_ms']} ms (issue 24's target "
              "for completion + MVS, fine stage included: 200 ms).", "",
              "| training step (batch 4, 3 sources) | median ms | steps/s |", "|---|---|---|"]
    for k, r in res["training_batch4"].items():
        lines.append(f"| {k} | {r['median_ms']} | {r['steps_per_s']} |")
    lines += ["", "| network | parameters |", "|---|---|"]
    lines += [f"| {k} | {v:,} |" for k, v in res["parameters"].items()]
    return "\n".join(lines) + "\n"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    p.add_argument("--height", type=int, default=192)
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--sources", type=int, default=7)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--quick", action="store_true", help="tiny size, 1 repeat (keeps the code from rotting)")
    a = p.parse_args()
    if a.quick:
        a.height, a.width, a.sources, a.repeats = 64, 96, 2, 1
    meta = header()
    res = run(a.height, a.width, a.sources, a.repeats, a.device)
    res.update(meta | {"height": a.height, "width": a.width, "sources": a.sources, "device": a.device})
    write_results(a.out, "networks_quick" if a.quick else "networks", res, markdown(res))
    print(markdown(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
