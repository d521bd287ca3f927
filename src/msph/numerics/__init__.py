"""The numerical methods, free of physics (PHYSICS.md §7): smoothing kernels, neighbour
search, the MSPH operators, their stability checks, particle lattices and the flux-form
conduction operator. The loops are in the C++ core (``cpp/``)."""
