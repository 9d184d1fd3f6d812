"""m64 with rng="default" reproduces numpy_script's V series bit for bit;
m64 with rng="hash" starts from tiheap's initial layer.

usage: python check_m64.py WORK   (WORK/off_tiheap_0_256.npz from rerun.sh)
"""
import os
import sys

import numpy as np
from m64 import Model64, hash_init

from tiheap.baselines import numpy_script

for av in ("adaptive", "limited"):
    for seed in (0, 1):
        ref = numpy_script.run(16, 10.0, 4, seed=seed, avalanche=av)
        mm = Model64(16, 10.0, seed, rng="default", avalanche=av)
        V = [np.exp(np.log(numpy_script.common.volume(mm.n)))]
        V = [numpy_script.common.volume(mm.n)]
        for _ in range(4):
            mm.shake()
            V.append(numpy_script.common.volume(mm.n))
        print(av, seed, "max |dV|/V:", np.max(np.abs(np.array(V) / ref - 1)))
t = np.load(os.path.join(sys.argv[1], "off_tiheap_0_256.npz"))
print("hash init == tiheap n0 (seeds 0..7):",
      all(np.array_equal(hash_init(s, 32), t["n0"][s]) for s in range(8)))
