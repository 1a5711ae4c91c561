"""Click to select: one click in one view, the whole object in 3D (qg select, POST /api/select).

    pixels.py     grow / shrink masks, well-spread prompt points, the pixel nearest a mask's centre
    seed.py       the Gaussians a mask lifts, the ring it leaves outside, where a seed shows in a view
    propagate.py  the algorithm: click -> SAM mask -> seed -> prompts in every view -> masks judged one by one
    run.py        one select on a QuerySession: click checked, SAM per view, masks reduced as a text query's

Pure functions underneath (pixels, seed, propagate take arrays, views and a predictor); run.py and the
commands (qg_dist/cli/select.py, qg_dist/serve) only orchestrate.
"""
