"""What the fork server of the generator's worker processes imports before it forks them
(:func:`sne_kornia.synth.writer.start_method`): the writer, and the compiled ray-casting kernels, loaded once here
so that every worker forked from it has them in memory instead of loading them from Numba's cache itself."""

from __future__ import annotations

from sne_kornia.synth import writer  # noqa: F401  (the workers' jobs live there)
from sne_kornia.synth._hits import warm_up

warm_up()
