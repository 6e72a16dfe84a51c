"""The built-in simulated VLM: the backend, its profiles, its targets and its fit.

* :mod:`~biteask.backends.simulated.backend` — :class:`SimulatedBackend`, the
  seeded simulator that answers every module's query;
* :mod:`~biteask.backends.simulated.profile` — its generative parameters and
  the built-in profiles (``paper``, ``confident-errors``, ``informative``,
  ``paper-slips``);
* :mod:`~biteask.backends.simulated.check` — its targets against the paper,
  as means over seeds;
* :mod:`~biteask.backends.simulated.fit`, ``observe``, ``latent`` —
  ``biteask fit-simulator``: a profile fitted to recordings.
"""

from biteask.backends.simulated.backend import SimulatedBackend, load_simulator_profile

__all__ = ["SimulatedBackend", "load_simulator_profile"]
