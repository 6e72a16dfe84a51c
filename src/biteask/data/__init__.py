"""Built-in data files: the food catalog, the dishes and the simulator profile."""
