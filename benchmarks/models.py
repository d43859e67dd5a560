"""Model benchmarks: training throughput (binary vs full-precision twin) and deployed sizes.

    python benchmarks/models.py --quick
    python benchmarks/models.py --sizes 64:32,224:64 --depths 18,34,50 --iters 5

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
    args = p.parse_args()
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
