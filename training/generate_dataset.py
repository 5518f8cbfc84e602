#!/usr/bin/env python
"""Generate a contact dataset (the paper's Sec. 2.5 sampling); same arguments as `jaxdem dataset`.

Example (the paper's size for sand particle-particle contacts, run in the background):
    nohup python training/generate_dataset.py --shape sand --n-vertices 400 --kind pp \
        --samples 1000000 --seed 1 --out data/sand_pp > data/sand_pp.log 2>&1 &
"""

import sys

from jaxdem.cli import main

if __name__ == "__main__":
    sys.exit(main(["dataset", *sys.argv[1:]]))
