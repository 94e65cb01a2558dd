"""Campaigns: many runs at once on Dask, above the simulator.

* :mod:`~fdo_pin.campaigns.work`: what a worker gets (a :class:`~fdo_pin.campaigns.work.RunFamily`:
  a run spec, :class:`~fdo_pin.sim.runspec.RunSpec`, and the scenario its seeds draw; and a seed)
  and the small row it returns;
* :mod:`~fdo_pin.campaigns.cluster`: the Dask client (an embedded ``LocalCluster`` or a scheduler's
  address) and the loop that collects rows with a progress bar, retries and Ctrl-C;
* :mod:`~fdo_pin.campaigns.sweep`: ``fdo-pin sweep``, N random runs and their statistics;
* :mod:`~fdo_pin.campaigns.tune`: ``fdo-pin tune``, an Optuna search over the controller's gains;
* :mod:`~fdo_pin.campaigns.commands`: the two subcommands.

Campaigns never reach into controllers: they build scenarios, resolve run specs
(:func:`fdo_pin.sim.runspec.resolve_run`), run them (:func:`fdo_pin.experiment.run_resolved`) and
read summaries. They need the ``campaigns`` extra
(``distributed``, ``optuna``, ``pyarrow``).
"""
