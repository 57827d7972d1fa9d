"""``python -m uavbls.golden``: recompute every learner's golden fingerprint and say whether it
moved (``--write`` commits the new ones). The command of :mod:`uavbls.study.golden`, kept at the
top of the package because it is the check every refactor is held to."""

import sys

from uavbls.study.golden import main

if __name__ == "__main__":
    sys.exit(main())
