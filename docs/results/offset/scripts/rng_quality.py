"""Statistical checks of tiheap's hop random numbers (the hash keys of
docs/model.md), against what independent uniform draws give.

Keys as tiheap forms them: K = combine(combine(combine(key(seed,2),k),s),b),
Kp = combine(K, p); R fraction = u01(combine(Kp,0)); direction by rejection
from combine(Kp, 2a+1), combine(Kp, 2a+2). Every statistic below has
expectation 0 for ideal draws (z = mean / SE).
"""
import numpy as np
from m64 import U32, combine, hash_directions, key

L = 32
seeds, shakes, bounces, npk = range(64), range(1, 5), range(3), 2
S = np.arange(L * L, dtype=U32)
F, CX, CY = [], [], []
for seed in seeds:
    kb = key(seed, 2)
    for k in shakes:
        ks = combine(kb, U32(k))
        for b in bounces:
            K = combine(combine(ks, S), U32(b))
            for p in range(npk):
                fr, cx, cy = hash_directions(combine(K, U32(p)))
                F.append(fr); CX.append(cx); CY.append(cy)
shape = (len(seeds), len(shakes), len(bounces), npk, L, L)
F = np.array(F).reshape(shape)
CX = np.array(CX).reshape(shape)
CY = np.array(CY).reshape(shape)
ANG = np.arctan2(CY, CX)


def z(name, x):
    x = np.asarray(x, float).ravel()
    m, se = x.mean(), x.std(ddof=1) / np.sqrt(x.size)
    print(f"{name:58s} {m:+.5f} +- {se:.5f}  z = {m / se:+6.2f}  (N = {x.size})")


print(f"packets: {F.size}")
z("R fraction - 1/2", F - 0.5)
z("R fraction^2 - 1/3", F ** 2 - 1 / 3)
z("cos phi", CX)
z("sin phi", CY)
z("cos 2phi", np.cos(2 * ANG))
z("sin 2phi", np.sin(2 * ANG))
z("cos 4phi", np.cos(4 * ANG))
fc = F - 0.5
z("(R-1/2) cos 2phi  (range vs axis/diagonal)", fc * np.cos(2 * ANG))
z("(R-1/2) cos 4phi", fc * np.cos(4 * ANG))
z("(R-1/2)(R'-1/2)*12, packets p=0,1 of one bounce", 12 * fc[:, :, :, 0] * fc[:, :, :, 1])
z("cos(phi - phi'), packets p=0,1 of one bounce",
  np.cos(ANG[:, :, :, 0] - ANG[:, :, :, 1]))
z("12 (R-1/2)(R'-1/2), bounces b, b+1 of a site", 12 * fc[:, :, :-1] * fc[:, :, 1:])
z("cos(phi - phi'), bounces b, b+1", np.cos(ANG[:, :, :-1] - ANG[:, :, 1:]))
z("12 (R-1/2)(R'-1/2), sites s, s+1 (j neighbours)", 12 * fc[..., :-1] * fc[..., 1:])
z("cos(phi - phi'), sites s, s+1", np.cos(ANG[..., :-1] - ANG[..., 1:]))
z("12 (R-1/2)(R'-1/2), sites i, i+1 (s, s+L)", 12 * fc[..., :-1, :] * fc[..., 1:, :])
z("cos(phi - phi'), sites i, i+1", np.cos(ANG[..., :-1, :] - ANG[..., 1:, :]))
z("12 (R-1/2)(R'-1/2), shakes k, k+1", 12 * fc[:, :-1] * fc[:, 1:])
z("cos(phi - phi'), shakes k, k+1", np.cos(ANG[:, :-1] - ANG[:, 1:]))
# Displacement at the typical launch range and at Rmax ~ 1.2 (later bounces)
rng = np.random.default_rng(12345)
for rmax in (24.0, 1.2, 2.0):
    di, dj = (F * rmax * CX).astype(int), (F * rmax * CY).astype(int)
    r = rng.random(F.size) * rmax
    phi = 2 * np.pi * rng.random(F.size)
    ei, ej = (r * np.cos(phi)).astype(int), (r * np.sin(phi)).astype(int)
    for nm, a, b in (("P(stay)", (di == 0) & (dj == 0), (ei == 0) & (ej == 0)),
                     ("<di^2+dj^2>", di * di + dj * dj, ei * ei + ej * ej)):
        a, b = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
        d = a.mean() - b.mean()
        se = np.hypot(a.std() / np.sqrt(a.size), b.std() / np.sqrt(b.size))
        print(f"Rmax={rmax:5.1f} {nm:12s} hash {a.mean():.5f}  default_rng {b.mean():.5f}  z = {d / se:+.2f}")
