"""Training a navigation policy (the library behind ``python -m nav.train``).

- :mod:`nav.training.spec` — :class:`~nav.training.spec.TrainSpec`, everything that defines a
  run, its allowed choices, and the agent a spec builds;
- :mod:`nav.training.metrics` — greedy evaluation, the convergence episode and the optimal
  path length (the definitions the run's outputs use);
- :mod:`nav.training.resume` — what a run records in its checkpoints' sidecars and how a run
  continues from one;
- :mod:`nav.training.finetune` — how a new run starts from a trained checkpoint's weights
  (``--init``, a fine-tune);
- :mod:`nav.training.runner` — :func:`~nav.training.runner.run_training`: the training loop
  and the files it writes.
"""
