"""The paper's table and learning curves (``python -m sb3_raif.report``).

Given rl-zoo3 log folders (``python -m sb3_raif.benchmark --out DIR`` or any rl-zoo3 ``-f``
folder: one, or several reported together, e.g. the full agent's and its ablations'), it writes the
paper-style report of :mod:`sb3_raif.zoo.report`: ``table.md`` in Table 2's layout beside the
paper's numbers, ``summary.json`` and ``curves_<env>.png``::

    python -m sb3_raif.report results/mc --out docs/results
    python -m sb3_raif.report results/mc results/ablation_no_ig --until-step 10000 --out docs/ablations

Otherwise it reads the CSVs that :class:`~sb3_raif.common.metrics_callback.EpisodeMetricsCallback`
writes (columns ``episode, return, length, success, env_steps, env_index, wall_time``), one CSV per
seed, grouped into runs (an algorithm on an env), and

* prints the table of section 4 / Table 2: ACR, R-S and SR over the last ``window`` (100) episodes of
  each seed, as mean +- std over the seeds (population std; 0 for one seed), and writes it to
  ``<out>/table.md`` and ``<out>/table.csv``;
* writes ``<out>/learning_curves.png``: the moving average (``--smooth`` episodes) of the return
  against env steps, one line per group, the mean over seeds with a band of +- one std.

Grouping: ``--label`` names the groups (once: every input is one group; once per input: one group each);
``NAME=PATH`` names one input; otherwise a directory input is one group named after it (every
``*.csv`` episode file under it is one seed), and a CSV file input belongs to the group named after
its folder, with a trailing seed part (``seed0``, ``_1``, ``-s2``, ...) dropped, or after the folder
above when the folder is only a seed name.

R-S needs the per-step reward offset: ``--offset``, else the ``offset`` of the CSV's ``.meta.json``
(written by the callback), else the suite's default from the names in the path.

Example::

    python -m sb3_raif.report logs/raif_mc logs/dreamer_mc --out reports/mc

Each command lives in a module of its own: ``cli`` (this report and the dispatch), ``episodes``
(the tables and curves of episode CSVs), ``preferences``, ``objective``; ``robustness`` is
:mod:`sb3_raif.zoo.robustness`.

``python -m sb3_raif.report preferences MODEL ENV --out FILE.png`` draws the paper's Figure 3 for a
saved RAIF: the model plays one episode of ``ENV`` and the PNG shows evenly spaced observations
(top) over CRSPP's goal images for them (a row per ``--mode``), per camera
(:mod:`sb3_raif.diagnostics.figures`); it also prints how close CRSPP's posterior is to the world model's
(:func:`sb3_raif.raif.visualization.preference_alignment`).

``python -m sb3_raif.report objective MODEL ENV --buffer PKL`` prints how much each term of G (reward,
CRSPP similarity, -IG) varies over imagined rollouts of the model's replay buffer, beside the return
scale its advantages are divided by, and how close the reward head, the continue head and the critic
are to their targets (:mod:`sb3_raif.diagnostics.objective_terms`).

``python -m sb3_raif.report robustness DIR ... --budget 10000 --goal 0.9`` prints the robustness
protocol of rl-zoo3 runs: per agent, env and compute path, the fraction of seeds whose
100-episode success rate reached the goal within the budget, the median first step and its
range (:mod:`sb3_raif.zoo.robustness`).
"""

from sb3_raif.report.cli import main
from sb3_raif.report.episodes import (
    collect_runs,
    format_table,
    learning_curve,
    plot_learning_curves,
    seed_metrics,
    summarize,
)

__all__ = [
    "collect_runs",
    "format_table",
    "learning_curve",
    "main",
    "plot_learning_curves",
    "seed_metrics",
    "summarize",
]
