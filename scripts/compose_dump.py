"""Every stage's composed config under each profile, as one JSON file: run it before and after a change to
the schema or the YAMLs (a merge, a regenerated section) and compare the two files; equal files mean every
stage sees the same config and the artifact keys stay.

    python scripts/compose_dump.py before.json   # ... change ...   python scripts/compose_dump.py after.json
    cmp before.json after.json
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from omegaconf import OmegaConf

from e2e_scale import study
from e2e_scale.stages import registry

log = logging.getLogger("compose_dump")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="JSON file to write")
    parser.add_argument("--profiles", nargs="+", default=["demo", "test", "paper"])
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    dump = {}
    for stage in registry.stages():
        for profile in args.profiles:
            cfg = study.compose([f"profile={profile}"], stage)
            dump[f"{stage}/{profile}"] = OmegaConf.to_container(cfg, resolve=False)
    args.out.write_text(json.dumps(dump, indent=1, sort_keys=True, default=str) + "\n")
    log.info("%d composed configs in %s", len(dump), args.out)


if __name__ == "__main__":
    main()
