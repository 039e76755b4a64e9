"""recon's compiled kernels (numba, cache=True: compiled once into __pycache__, then loaded), apart from the
code that calls them."""
