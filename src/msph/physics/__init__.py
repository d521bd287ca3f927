"""Physics of PHYSICS.md §2-§5: properties, material model, kinetics, energy terms, columns."""
