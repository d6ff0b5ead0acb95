"""``rzeppa check FILE``: validate a study file without computing anything."""

from __future__ import annotations

import json
import sys

from ._common import _fail


def cmd_check(args) -> int:
    """Load the study file and make every check a command makes before it computes (the
    loader's keys, types and ranges, and the allocation problem's bounds); print the resolved
    study (every key, defaults filled in, engineering units) as JSON on stdout.  Exit 2 with
    one line on the first problem."""
    from .. import config

    try:
        study = config.load(args.config)
    except config.ConfigError as e:
        return _fail(str(e))
    json.dump(study.resolved, sys.stdout, indent=2)
    sys.stdout.write("\n")
    if not args.quiet:
        print(f"rzeppa: {args.config}: valid (case {study.case}, method "
              f"{study.resolved['solver']['method']}, contact model "
              f"{study.resolved['contact']['model']})", file=sys.stderr)
    return 0
