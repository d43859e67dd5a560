"""Model benchmarks: training throughput (binary vs full-precision twin) and deployed sizes.

    python benchmarks/models.py --quick
    python benchmarks/models.py --sizes 64:32,224:64 --depths 18,34,50 --iters 5
    python benchmarks/models.py --cpu-variants --threads 2     # eager vs channels_last vs torch.compile

Throughput: images/s of one training step (forward + backward + Adam step, cross
entropy over ``--places`` classes), after one warm-up step. Goal: the binary
model costs <= 1.3x its twin per image. Sizes: deployed MiB (Larq's rule,
``vprsearch.vpr.size``) of ForestsNet-18/34/50 at 224x224, width 64, for
descriptor_dim 256..4096, beside the paper's (ForestsNet Table 7: 1.53, 2.73, 3.99 MiB).
Not run by the tests.
"""

from __future__ import annotations

import argparse
import importlib.util
import time

import torch
import torch.nn.functional as F

from vprsearch.vpr import build_model, model_size
from vprsearch.vpr.build import full_precision_twin_config

PAPER_MIB = {18: 1.53, 34: 2.73, 50: 3.99}  # ForestsNet Table 7 (descriptor_dim 1024)


def train_throughput(name: str, config: dict, image: int, batch: int, iters: int, places: int, seed: int) -> float:
    """Images per second of forward + backward + Adam step."""
    torch.manual_seed(seed)
    model = build_model(name, config, num_places=places).train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(batch, 3, image, image, generator=g)  # [B, 3, H, W]
    y = torch.randint(0, places, (batch,), generator=g)

    def step() -> None:
        loss = F.cross_entropy(model.classifier(model(x)), y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    step()  # warm-up (allocations, oneDNN kernels)
    t0 = time.perf_counter()
    for _ in range(iters):
        step()
    return batch * iters / (time.perf_counter() - t0)


def _variant_step(name: str, config: dict, variant: str, batch: int, places: int, seed: int):
    """One training step of ForestsNet at 64x64 in ``variant`` (eager, channels_last,
    compile), and the model it trains; the data and initial weights depend on the seed only."""
    torch.manual_seed(seed)
    model = build_model(name, config, num_places=places).train()
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(batch, 3, 64, 64, generator=g)  # [B, 3, 64, 64]
    y = torch.randint(0, places, (batch,), generator=g)
    if variant == "channels_last":
        model = model.to(memory_format=torch.channels_last)
        x = x.contiguous(memory_format=torch.channels_last)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    forward = torch.compile(model) if variant == "compile" else model

    def step() -> float:
        loss = F.cross_entropy(model.classifier(forward(x)), y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        return float(loss.detach())

    return step


def cpu_variants(args: argparse.Namespace) -> None:
    """``--cpu-variants``: images/s of ForestsNet-18 at 64x64 (batch ``--batch``, default
    64), binary and its full-precision twin, eager against channels_last and
    torch.compile, with each variant's loss after the timed steps beside eager's (the
    same seed, so a difference is the variant's numerics)."""
    cfg = {"depth": 18, "width": 8, "image_size": [64, 64], "stem": "small", "stage1_stride": 2, "out_stage": 3}
    print(
        f"\nCPU training throughput, ForestsNet-18 64x64 width 8 (the main job's), batch {args.batch}, "
        f"{args.iters} steps after {args.warmup} warm-up, {torch.get_num_threads()} threads"
    )
    print(f"{'model':<8}{'variant':<15}{'img/s':>9}{'x eager':>9}{'loss':>10}{'eager loss':>12}{'first step s':>14}")
    for label, config in (("binary", cfg), ("FP twin", full_precision_twin_config("forestsnet", cfg))):
        base = None
        for variant in ("eager", "channels_last", "compile"):
            try:
                step = _variant_step("forestsnet", config, variant, args.batch, args.places, args.seed)
                t0 = time.perf_counter()
                for _ in range(args.warmup):
                    step()
                first = time.perf_counter() - t0
                t0 = time.perf_counter()
                for _ in range(args.iters):
                    loss = step()
                ips = args.batch * args.iters / (time.perf_counter() - t0)
            except Exception as exc:  # noqa: BLE001 - a variant this machine cannot run is reported
                print(f"{label:<8}{variant:<15} failed: {type(exc).__name__}: {str(exc).splitlines()[0][:80]}")
                continue
            if base is None:
                base = (ips, loss)
            print(
                f"{label:<8}{variant:<15}{ips:>9.1f}{ips / base[0]:>9.2f}{loss:>10.4f}{base[1]:>12.4f}{first:>14.1f}",
                flush=True,
            )


def throughput_table(sizes: list[tuple[int, int]], depths: list[int], args: argparse.Namespace) -> None:
    print(
        f"\nTraining throughput (images/s; batch {args.batch}, {args.iters} steps, {torch.get_num_threads()} threads)"
    )
    print(f"{'model':<18}{'image':>6}{'width':>6}{'binary':>10}{'twin':>10}{'bin/twin time':>15}")
    for image, width in sizes:
        for depth in depths:
            if image >= 160 and args.quick and depth != 18:
                continue  # 224 px on 2 cores: depth 18 only in quick mode
            cfg = {
                "depth": depth,
                "width": width,
                "image_size": [image, image],
                "stem": "small" if image <= 96 else "imagenet",
            }
            b = train_throughput("forestsnet", cfg, image, args.batch, args.iters, args.places, args.seed)
            t = train_throughput(
                "forestsnet",
                full_precision_twin_config("forestsnet", cfg),
                image,
                args.batch,
                args.iters,
                args.places,
                args.seed,
            )
            print(f"{'ForestsNet-' + str(depth):<18}{image:>6}{width:>6}{b:>10.1f}{t:>10.1f}{t / b:>15.2f}")
        if importlib.util.find_spec("vprsearch.vpr.capsnet") is not None and image <= 96:
            cfg = {"width": width, "activation_binarizer": "leaky_sign", "weight_binarizer": "dorefa"}
            try:
                b = train_throughput("capsnet", cfg, image, args.batch, args.iters, args.places, args.seed)
                t = train_throughput(
                    "capsnet",
                    full_precision_twin_config("capsnet", cfg),
                    image,
                    args.batch,
                    args.iters,
                    args.places,
                    args.seed,
                )
                print(f"{'CapsNet':<18}{image:>6}{width:>6}{b:>10.1f}{t:>10.1f}{t / b:>15.2f}")
            except (ValueError, RuntimeError) as exc:  # the other model may not take these keys
                print(f"CapsNet skipped: {exc}")


def size_table(dims: list[int]) -> None:
    print("\nDeployed size at 224x224, width 64, mixer_forests (MiB; classifier excluded)")
    print(f"{'depth':<7}" + "".join(f"{'d=' + str(d):>9}" for d in dims) + f"{'paper':>9}{'FP32 twin':>11}")
    for depth in (18, 34, 50):
        row = []
        for d in dims:
            cfg = {"depth": depth, "descriptor_dim": d}
            row.append(model_size(build_model("forestsnet", cfg, None)).mib)
        twin = model_size(build_model("forestsnet", full_precision_twin_config("forestsnet", {"depth": depth}), None))
        print(f"{depth:<7}" + "".join(f"{v:>9.2f}" for v in row) + f"{PAPER_MIB[depth]:>9.2f}{twin.mib:>11.2f}")
    print("\nBreakdown, ForestsNet-18 (d=1024):")
    print(model_size(build_model("forestsnet", {"depth": 18}, None)).table())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="few steps, 224 px for depth 18 only")
    p.add_argument("--sizes", default="64:32,224:64", help="image:width pairs, comma separated")
    p.add_argument("--depths", default="18,34,50")
    p.add_argument("--dims", default="256,512,1024,2048,4096")
    p.add_argument("--batch", type=int, default=None, help="default 16 (8 with --quick)")
    p.add_argument("--iters", type=int, default=None, help="default 5 (2 with --quick)")
    p.add_argument("--places", type=int, default=100)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-throughput", action="store_true")
    p.add_argument("--cpu-variants", action="store_true", help="only eager vs channels_last vs torch.compile")
    p.add_argument("--warmup", type=int, default=2, help="untimed steps first (--cpu-variants)")
    args = p.parse_args()
    if args.cpu_variants:
        args.batch = args.batch or 64
        args.iters = args.iters or 5
        if args.threads:
            torch.set_num_threads(args.threads)
        cpu_variants(args)
        return
    args.batch = args.batch or (8 if args.quick else 16)
    args.iters = args.iters or (2 if args.quick else 5)
    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        sizes = [tuple(int(v) for v in s.split(":")) for s in args.sizes.split(",")]
        depths = [int(d) for d in args.depths.split(",")]
        dims = [int(d) for d in args.dims.split(",")]
    except ValueError:
        p.error("--sizes is image:width[,image:width...]; --depths/--dims are comma-separated ints")
    if not args.no_throughput:
        throughput_table(sizes, depths, args)  # type: ignore[arg-type]
    size_table(dims)


if __name__ == "__main__":
    main()
