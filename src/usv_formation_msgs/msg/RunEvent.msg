# A run-level event: a node reports a fatal condition (bad data in lockstep, a timeout) or the
# plant reports the end of the run. The orchestrator ends the run on a FATAL event.

uint8 INFO=0
uint8 WARN=1         # spec §16.2: a neighbour's link class changed (fresh -> stale -> lost -> fresh)
uint8 FATAL=2
uint8 DONE=3

std_msgs/Header header

uint8 level          # INFO, WARN, FATAL or DONE
string node          # fully qualified name of the reporting node
uint32 vessel_id     # vessel concerned (1-based), 0 if none
uint64 k             # control step concerned
string text          # human-readable description
