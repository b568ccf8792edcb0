"""`python -m sginit_ros.cli` (torchrun launches training this way)."""
import sys

from sginit_ros.cli import main

sys.exit(main())
