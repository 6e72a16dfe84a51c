"""One pydantic model per input file format, and what they share.

* :mod:`biteask.formats.foods`: ``foods.toml``, the food catalog;
* :mod:`biteask.formats.dishes`: ``dishes.toml``, checked against a catalog;
* :mod:`biteask.formats.simulator`: ``simulator.toml``, the simulator profile;
* :mod:`biteask.formats.base`: the base model (frozen, no unknown fields),
  :func:`~biteask.formats.base.fail` (a problem at a field), the TOML reader.

The runtime objects (:class:`~biteask.foods.FoodCatalog`,
:class:`~biteask.foods.Dish`, the simulator's profile) are built from the
validated models by the loaders in :mod:`biteask.foods` and
:mod:`biteask.backends.simulated.profile`.
"""
