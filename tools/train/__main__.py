"""``python -m tools.train``: regenerate the shipped drift predictor (see ``tools.train.train``)."""

import sys

from tools.train.train import main

# The guard matters: simulation workers are spawned, and spawn re-imports the main module.
if __name__ == "__main__":
    sys.exit(main())
