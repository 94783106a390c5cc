"""Pictures and diagnostics of a trained agent, apart from the algorithm: goal and prediction images
for TensorBoard (:mod:`~sb3_raif.diagnostics.image_logging`), episodes and figure files
(:mod:`~sb3_raif.diagnostics.figures`), the goal images' fit (:mod:`~sb3_raif.diagnostics.preference_fit`)
and the terms of G over replayed updates (:mod:`~sb3_raif.diagnostics.objective_terms`; for the
EFE baselines, whose module this layer does not import: :mod:`sb3_raif.daivpg.efe_fit`).

They read an agent through its public parts; the algorithm (``sb3_raif.raif``) never imports them.
"""
