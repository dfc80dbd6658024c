"""``python -m tools.train``: regenerate the shipped drift predictor (see ``tools.train.train``)."""

import sys

from tools.train.train import main

sys.exit(main())
