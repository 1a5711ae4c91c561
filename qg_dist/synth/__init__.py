"""Labelled synthetic 3DGS scenes (``qg synth``): a growing city, a tabletop room or one street (sparse at
small N), written block by block.

    from qg_dist.synth import synth_scene, make_plan, generate_scene
    plan = synth_scene("city", 1_000_000, seed=0, out_dir="out/city")   # files
    plan = make_plan("indoor", 100_000, seed=0); scene, labels = generate_scene(plan)   # in memory
    synth_scene("street", 60_000, seed=0, out_dir="out/street", width=320, height=240)  # sparse street

Modules: ``primitives`` (surface patches -> flat oriented Gaussians), ``objects`` (shared object geometry),
``city`` / ``indoor`` / ``street`` (layouts and camera pools, one ``layout.Regime`` each), ``nuisances``
(floaters, haze, sky), ``layout`` (budgets, unique texts, coarse classes), ``visibility`` (projection +
occlusion test, greedy camera selection), ``camera_plan`` (which views, held-out views, order), ``build``
(pipeline, bounded memory shuffle and writers).
"""

from qg_dist.synth.build import SynthPlan, generate_scene, make_plan, synth_scene

__all__ = ["SynthPlan", "generate_scene", "make_plan", "synth_scene"]
