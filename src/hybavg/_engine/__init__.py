"""hybavg's compiled engine, compiled once for every model and cached on disk.

- :mod:`.contract`: the one definition of every constant shared by the kernels and Python (model
  descriptor slots, status codes, info slots, work-array rows);
- :mod:`.calls`: calls into a model's compiled functions through their addresses;
- :mod:`.kernels`: Runge-Kutta steps, dense output, event location, flow segments;
- :mod:`.rmap`: one return-map cycle with its exact Jacobian, Newton's method, parallel batches;
- :mod:`.warmup`: compiles every entry point ahead of time and announces it.

The first engine module to import Numba (:mod:`.calls`) installs hybavg's Numba cache location
(:mod:`hybavg._cache`), which must be in place before any engine function is defined. The
contract imports nothing, so ``import hybavg`` stays light.
"""
