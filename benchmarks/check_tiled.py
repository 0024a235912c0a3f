"""The tiled (GPU) solve against the per-thread solve on the CPU, with the learned pose prior in the model: the
same problem, the same answer (run on a CUDA machine: python -m benchmarks.check_tiled)."""

from __future__ import annotations

import numpy as np
import warp as wp
from wtrack.kernels import choose_implementation, make_scratch, solve

from wtrack.synth import solve_problem


def main() -> int:
    wp.init()
    out = {}
    for device in ("cpu", "cuda"):
        tr, model, data = solve_problem(64, device)
        impl = choose_implementation(model, device, tr.params)
        solve(model, data, tr.params, make_scratch(model, 64, device, impl))
        out[device] = (impl, data.dof.numpy(), data.energy.numpy(), model.arrays.prior_const.shape[0])
    (ci, cd, ce, ck), (gi, gd, ge, gk) = out["cpu"], out["cuda"]
    print(f"# tiled vs thread solve, 64 slots, learned prior with {gk} components: cpu={ci}, cuda={gi}")
    print(
        f"max |dof diff| {np.abs(cd - gd).max():.2e}, max |energy diff| {np.abs(ce - ge).max():.2e} "
        f"(energies {ce.min():.2f}..{ce.max():.2f})"
    )
    ok = ck == gk > 0 and gi == "tiled" and np.abs(cd - gd).max() < 1e-2 and np.abs(ce - ge).max() < 1e-2
    print("same answer" if ok else "DIFFERENT")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
