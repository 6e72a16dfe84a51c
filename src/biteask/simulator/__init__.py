"""The built-in simulator checked and fitted (the backend is :mod:`biteask.backends.simulated`).

* :mod:`~biteask.simulator.check` — the simulator's targets against the paper, as means over seeds;
* :mod:`~biteask.simulator.fit` — ``biteask fit-simulator``: a profile fitted to a recording;
* :mod:`~biteask.simulator.observe` — what a recording or a simulation says, in numbers.
"""
