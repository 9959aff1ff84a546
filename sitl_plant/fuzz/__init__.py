"""Seeded hostile-traffic fuzzer of the plant server (``python -m sitl_plant.fuzz --help``).

The modules, bottom up:

* ``obeyed``: what the unsigned plant obeys by design, so the fuzzer never sends it unsigned.
* ``draws``: the seeded random draws (hostile values, messages, commands, framing).
* ``broken``, ``param_abuse``, ``stream_abuse``, ``signing_attack``: the builders per kind.
* ``generate``: ``hostile_datagrams``, the pure, seeded fuzz-phase datagrams.
* ``link_grab``: the datagrams sent before the legitimate client's first frame.
* ``report``: ``FuzzConfig`` and ``FuzzReport`` with its verdicts; ``table``: its printout.
* ``client``, ``sender``, ``plant_process``, ``readouts``, ``run``: the run over the wire
  (``run_fuzz``); ``__main__``: the command line.
"""

from sitl_plant.fuzz.broken import MAX_RANDOM_LEN
from sitl_plant.fuzz.generate import (KINDS, LINKS, MAX_DATAGRAM, OBEY_ME, SIGNING_KINDS,
                                      DatagramGenerator, default_param_specs, hostile_datagrams)
from sitl_plant.fuzz.link_grab import GRAB_KINDS, UNKNOWN_12, link_grab_datagrams
from sitl_plant.fuzz.report import FuzzConfig, FuzzReport
from sitl_plant.fuzz.run import run_fuzz
from sitl_plant.fuzz.signing_attack import SigningAttack
from sitl_plant.fuzz.table import format_report

__all__ = [
    "DatagramGenerator", "FuzzConfig", "FuzzReport", "GRAB_KINDS", "KINDS", "LINKS",
    "MAX_DATAGRAM", "MAX_RANDOM_LEN", "OBEY_ME", "SIGNING_KINDS", "SigningAttack", "UNKNOWN_12",
    "default_param_specs", "format_report", "hostile_datagrams", "link_grab_datagrams",
    "run_fuzz",
]
