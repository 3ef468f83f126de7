"""PyTorch (float64, 2 threads) timings of what benches/conv3d.rs times, for a side-by-side.

Each case runs twice to warm up, then REPS times (default 5, the CNN 7; `--reps N` sets all);
the best and the median are printed. The first line says whether glibc's huge pages for
malloc were asked for (GLIBC_TUNABLES=glibc.malloc.hugetlb=1, which our bench's first line
also reports): compare best with best, each side run with and without it.

Run: python3 gr-nn/benches/conv3d_torch.py [--reps N]
     GLIBC_TUNABLES=glibc.malloc.hugetlb=1 python3 gr-nn/benches/conv3d_torch.py
"""

import argparse
import os
import statistics
import time

import torch

torch.set_num_threads(2)
torch.manual_seed(0)
DT = torch.float64


WARMUP = 2


def best_of(f, reps):
    """The best and the median wall time of `reps` runs of `f` after `WARMUP` runs."""
    for _ in range(WARMUP):
        f()
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return min(times), statistics.median(times)


def cpu_model():
    try:
        with open("/proc/cpuinfo") as info:
            for line in info:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, help="timed runs of every case")
    args = parser.parse_args()

    conv = torch.nn.Conv3d(64, 64, 3, padding="same", dtype=DT)
    x = torch.randn(4, 64, 22, 22, 22, dtype=DT, requires_grad=True)

    def fwd():
        with torch.no_grad():
            conv(x)

    def fwd_bwd():
        conv.zero_grad()
        x.grad = None
        (conv(x) ** 2).mean().backward()

    layers = [torch.nn.Conv3d(25, 64, 3, padding="same", dtype=DT), torch.nn.GELU()]
    for _ in range(4):
        layers += [torch.nn.Conv3d(64, 64, 3, padding="same", dtype=DT), torch.nn.GELU()]
    layers.append(torch.nn.Conv3d(64, 25, 3, padding="same", dtype=DT))
    net = torch.nn.Sequential(*layers)
    xin = torch.randn(4, 25, 22, 22, 22, dtype=DT)

    def cnn():
        net.zero_grad()
        (net(xin) ** 2).mean().backward()

    tunables = os.environ.get("GLIBC_TUNABLES", "")
    hugetlb = "glibc.malloc.hugetlb=1" in tunables.split(":")
    print(
        f"torch {torch.__version__}, threads {torch.get_num_threads()}, CPU: {cpu_model()}, "
        f"glibc.malloc.hugetlb=1: {'set' if hugetlb else 'not set'} "
        f"(GLIBC_TUNABLES {tunables or 'unset'})"
    )
    for name, f, reps in [
        ("conv3d 64->64 k3 same, 4x22^3, forward", fwd, 5),
        ("conv3d 64->64 k3 same, 4x22^3, forward+backward", fwd_bwd, 5),
        ("cnn 25-64-64-64-64-64-25 gelu, 4x22^3, forward+backward", cnn, 7),
    ]:
        reps = args.reps or reps
        best, med = best_of(f, reps)
        print(f"{name}: best {best * 1e3:.1f} ms, median {med * 1e3:.1f} ms of {reps} runs")


if __name__ == "__main__":
    main()
