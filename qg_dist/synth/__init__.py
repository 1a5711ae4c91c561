"""Labelled synthetic 3DGS scenes (``qg synth``): a growing city or a tabletop room, written block by block.

    from qg_dist.synth import synth_scene, make_plan, generate_scene
    plan = synth_scene("city", 1_000_000, seed=0, out_dir="out/city")   # files
    plan = make_plan("indoor", 100_000, seed=0); scene, labels = generate_scene(plan)   # in memory

Modules: ``primitives`` (surface patches -> flat oriented Gaussians), ``objects`` (shared object geometry),
``city`` / ``indoor`` (layouts and camera pools), ``nuisances`` (floaters, haze, sky), ``layout`` (budgets,
unique texts), ``visibility`` (projection + occlusion test, camera selection), ``build`` (pipeline, bounded
memory shuffle and writers).
"""

from qg_dist.synth.build import SynthPlan, generate_scene, make_plan, synth_scene

__all__ = ["SynthPlan", "generate_scene", "make_plan", "synth_scene"]
