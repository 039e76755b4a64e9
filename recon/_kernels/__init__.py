"""recon's numba kernels, apart from the code that calls them (one module per family):

    nnls     the Lawson-Hanson NNLS of recon.solve (nnls_ws, solve_many's shared Gram matrix)
    rays     the exact-ray operator of recon.render (ray_matrix, RayOperator's project / backproject)
    blobs    the blob-to-voxel operator of recon.refine (blob_voxel_matrix, BlobVoxelOperator)
    splats   the volumetric LDI billboards of recon.ibr
    fit      the image term of recon.spacetime's fit (value and gradient from one pass over the ray matrix)
    flow     the Horn-Schunck iterations of recon.spacetime's velocity estimate

They are numba-compiled with cache=True: numba writes the machine code into recon/_kernels/__pycache__ (or
NUMBA_CACHE_DIR) on first use and every later process loads it from there; `python -m pipeline.precompile`
(scripts/setup.sh) compiles every signature a take needs ahead of use. Each kernel keeps the name and the
arithmetic it had in its caller's module; the callers import them from here. Nothing is imported here, so
that importing the package compiles nothing.
"""
