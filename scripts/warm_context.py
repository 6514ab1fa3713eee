"""Fill the reconstruction cache of notebooks/temporal_context.py for one survey, so that two
surveys can be scored on two cores at once: `python scripts/warm_context.py ur & python
scripts/warm_context.py rm & wait`, then run the notebook (it reads the cache)."""

import sys

from studyutils.recon import context_bench, methods
from studyutils.sim import dataset as dsm
from studyutils.study import config

family = sys.argv[1]
quick = "--quick" in sys.argv
cfg = config.preset_for(quick)
ds = dsm.build_dataset(cfg, family, progress=False)
idx = context_bench.test_frames(ds, family, quick)
with_ctx = methods.available("ours", cfg, family) and methods.default_past("ours", cfg, family) > 0
context_bench.run_family(ds, cfg, family, idx, with_ctx, surface=dsm.survey_surface(cfg, family))
print(f"{family}: {len(idx)} frames scored")
