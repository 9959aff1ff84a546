"""A fuzz report as the readable table of figures and verdicts the CLI prints."""

from __future__ import annotations

from sitl_plant.fuzz.report import FuzzReport


def format_report(report: FuzzReport) -> str:
    """The readable table of figures and verdicts."""
    lines = [f"  {name:22s} {value}" for name, value in _rows(report)]
    lines.append("verdicts")
    verdicts = report.verdicts()
    width = max(30, *map(len, verdicts))
    lines += [f"  {name:{width}s} {'PASS' if ok else 'FAIL'}" for name, ok in verdicts.items()]
    return "\n".join(lines)


def _rows(r: FuzzReport) -> list[tuple[str, str]]:
    c = r.config
    mode = "signed (MAV_SIGN_CFG=2)" if c["signing"] else "unsigned"
    lost = r.datagrams_to_plant - r.plant_datagrams_received
    rows = [
        ("link grab", f"{sum(r.grab_by_kind.values())} datagrams before the first legitimate "
                      f"frame ({_kinds(r.grab_by_kind)}); the fuzzer's sockets received "
                      f"{r.fuzz_socket_datagrams} datagrams ({r.fuzz_socket_messages} messages) "
                      f"from the plant in the whole run"),
        ("fuzz", f"{sum(r.sent_by_kind.values())} datagrams ({r.fuzz_bytes / 1e6:.1f} MB) at "
                 f"{c['rate_hz']:g}/s asked, {r.fuzz_rate_hz:.0f}/s sent, seed {c['seed']}, "
                 f"{mode}; {r.send_errors} send errors"),
        ("by kind", _kinds(r.sent_by_kind)),
        ("fuzz wall time", f"{r.fuzz_wall_s:.2f} s (generated in {r.generate_s:.1f} s)"),
        ("telemetry offboard", f"baseline {r.baseline_telemetry_hz:.1f} msg/s, fuzz "
                               f"{r.fuzz_telemetry_hz:.1f} msg/s, ratio {r.telemetry_ratio:.3f}"),
        ("telemetry gcs", f"baseline {r.baseline_gcs_telemetry_hz:.1f} msg/s, fuzz "
                          f"{r.fuzz_gcs_telemetry_hz:.1f} msg/s"),
        ("heartbeat offboard", f"baseline {r.baseline_heartbeat_hz:.3f} Hz, fuzz "
                               f"{r.fuzz_heartbeat_hz:.3f} Hz; (base_mode, custom_mode, "
                               f"system_status) {r.heartbeats_baseline} -> {r.heartbeats_after}"),
        ("armed / mode changed", f"{_yes(r.armed_seen)} / {_yes(r.mode_changed)}"),
        ("parameters", f"{r.params_read} read; changed: {', '.join(r.params_changed) or 'none'}"
                       + (f"; missing after: {', '.join(r.params_missing_after)}"
                          if r.params_missing_after else "")),
        ("plant", f"exit code {r.plant_exit_code}, {r.exit_s:.2f} s from SIGTERM; "
                  f"clock slips {r.clock_slips}, late timers {r.late_timers}"),
        ("plant received", f"{r.plant_datagrams_received} of {r.datagrams_to_plant} datagrams "
                           f"sent to it ({lost} dropped by a full socket buffer), "
                           f"{r.plant_malformed} malformed frames"),
        ("handler errors", f"{r.handler_errors}" + (f" ({r.handler_error_kinds})"
                                                    if r.handler_errors else "")),
        ("ground-truth log", f"{r.log_rows} rows, {r.log_nonfinite_rows} with non-finite values"
                             + (f" (first: {r.log_nonfinite_example})"
                                if r.log_nonfinite_example else "")),
        ("legit bad frames", str(r.legit_bad_frames)),
    ]
    if r.signing_counters:
        rows.append(("signing", ", ".join(f"{k} {v}" for k, v in r.signing_counters.items())))
    return rows


def _kinds(by_kind: dict[str, int]) -> str:
    return ", ".join(f"{k} {v}" for k, v in by_kind.items())


def _yes(flag: bool) -> str:
    return "yes" if flag else "no"
