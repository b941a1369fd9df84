#!/bin/bash
# Writes old_neighbors.py beside this script: jdem/neighbors.py of stop 23's last commit
# (ec1af39), with its ContactList taken from the tree's module (one pytree class for both), for
# search_ab.py and step_ab.py (T16).   bash docs/bench/stop24/old_neighbors.sh
here="$(cd "$(dirname "$0")" && pwd)"
git -C "$here" show ec1af39:jdem/neighbors.py | python3 -c '
import sys
s = sys.stdin.read()
a = s.index("@pytree_dataclass\nclass ContactList")
b = s.index("def _pad(system")
print(s[:a] + "from jdem.neighbors import ContactList  # noqa: E402\n\n\n" + s[b:], end="")
' > "$here/old_neighbors.py"
