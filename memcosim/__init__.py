"""memcosim: one console command, ``memcosim SUBCOMMAND ...``, for the ``python -m`` tools.

The packages are :mod:`accel` (the accelerator, circuit level), :mod:`nav` (the navigation
problem), :mod:`cosim` (the co-simulation), :mod:`fmu` (the vehicle's FMU) and :mod:`reports`
(the paper's tables); this package only dispatches (:mod:`memcosim.cli`).
"""
