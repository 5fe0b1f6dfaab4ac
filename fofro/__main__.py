"""``python -m fofro``: the same as the ``fofro`` command."""

import sys

from fofro.cli import main
from fofro.stack import exit_with_parent

exit_with_parent()  # a child of `fofro sitl` ends with it (a no-op otherwise)
sys.exit(main())
