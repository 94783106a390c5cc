"""Pictures and diagnostics of a trained agent, apart from the algorithm: goal and prediction images
for TensorBoard (:mod:`~sb3_raif.diagnostics.image_logging`), episodes and figure files
(:mod:`~sb3_raif.diagnostics.figures`), the goal images' fit (:mod:`~sb3_raif.diagnostics.preference_fit`)
the terms of G over replayed updates (:mod:`~sb3_raif.diagnostics.objective_terms`) and the EFE
baselines' value and policy on replayed batches (:mod:`~sb3_raif.diagnostics.efe_fit`).

They read an agent through its public parts; the algorithm (``sb3_raif.raif``) never imports them.
"""
