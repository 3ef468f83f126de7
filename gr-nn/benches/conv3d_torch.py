"""PyTorch (float64, 2 threads) timings of what benches/conv3d.rs times, for a side-by-side.

Run: python3 gr-nn/benches/conv3d_torch.py
"""

import time

import torch

torch.set_num_threads(2)
torch.manual_seed(0)
DT = torch.float64


def best_of(f, reps):
    f()  # warm-up
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return min(times), sorted(times)[len(times) // 2]


def main():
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

    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}")
    for name, f, reps in [
        ("conv3d 64->64 k3 same, 4x22^3, forward", fwd, 5),
        ("conv3d 64->64 k3 same, 4x22^3, forward+backward", fwd_bwd, 3),
        ("cnn 25-64-64-64-64-64-25 gelu, 4x22^3, forward+backward", cnn, 2),
    ]:
        best, med = best_of(f, reps)
        print(f"{name}: best {best * 1e3:.1f} ms, median {med * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
