"""One module per step of Lu Jue's analytical chain; each keeps its closed-form
start apart from the conditioned refinement on :mod:`closerange.lsq`."""
