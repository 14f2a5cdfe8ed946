#!/usr/bin/env bash
# The one test command: pytest over tests/ and src/*/test/ (see pytest.ini), in .venv.
# Extra arguments go to pytest (e.g. ./test.sh -m "not slow", ./test.sh tests/test_msgs.py -x).
# ./test.sh --under-load [--repeat N] [--busy N]: the multi-process DDS tests while busy processes
# keep every core at 100 %, the load-sensitive ones repeated (benchmarks/load_harness.py).
# Every process gets ROS isolation: discovery on localhost only, and a ROS_DOMAIN_ID chosen per
# run (unless already set) so concurrent runs on one machine do not see each other's topics.
set -uo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"

export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(($$ % 100 + 1))}"

if [[ ! -x .venv/bin/python ]]; then
    echo "test.sh: .venv missing: run ./setup.sh first" >&2
    exit 2
fi
echo "test.sh: ROS_AUTOMATIC_DISCOVERY_RANGE=$ROS_AUTOMATIC_DISCOVERY_RANGE ROS_DOMAIN_ID=$ROS_DOMAIN_ID"

if [[ "${1:-}" == "--under-load" ]]; then
    shift
    exec .venv/bin/python benchmarks/load_harness.py "$@"
fi

.venv/bin/python -m pytest -q "$@"
rc=$?
if [[ $rc -eq 5 ]]; then
    echo "test.sh: pytest collected no tests: failing" >&2
    exit 1
fi
exit "$rc"
