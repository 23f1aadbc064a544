import os

os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402

# The test models are tiny: intra-op threads only add synchronisation, and on a busy 2-core
# machine two spinning threads made a training step 12x slower (measured).
torch.set_num_threads(1)
