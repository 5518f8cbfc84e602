#!/usr/bin/env python
"""Train contact nets on a dataset; same arguments as `jaxdem train`.

Example (Table-1 sizes, resumable from OUT/train_pp if killed, run in the background):
    nohup python training/train.py --data data/sand400_pp_s1 --kind pp --out out/nets/sand \
        > out/nets/sand_pp.log 2>&1 &
The recipe of the shipped nets is `training/pretrained.py`.
"""

import sys

from jaxdem.cli import main

if __name__ == "__main__":
    sys.exit(main(["train", *sys.argv[1:]]))
