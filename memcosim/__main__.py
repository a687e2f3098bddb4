"""``python -m memcosim``: the same as the ``memcosim`` console command."""

import sys

from memcosim.commands import main

if __name__ == "__main__":
    sys.exit(main())
