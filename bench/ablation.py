#!/usr/bin/env python3
"""The ablation as a bench script: the same as `sginit bench`.

  .venv/bin/python bench/ablation.py --suite paper --priors guided=G.pt unguided=U.pt --out OUT
"""
import sys

from sginit_ros.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
