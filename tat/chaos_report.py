"""The books of a `tat chaos` run, closed once its faults are over (`close_books`: every
episode stored once or still spooled, the versions, the actors' memory, what the rogue's
messages did), judged check by check (`judge`) and printed (`print_report`)."""
from __future__ import annotations

import time
from collections import Counter

from tat.bus.monitor import RunMonitor
from tat.bus.schemas import MAX_VERSION
from tat.chaos_faults import Chaos
from tat.chaos_schedule import KINDS
from tat.supervise import Supervisor


def close_books(chaos: Chaos, sup: Supervisor, monitor: RunMonitor) -> dict:
    """Versions and actors first (while running), then stop the actors gracefully and count."""
    books, c = chaos.books, chaos.config
    latest = books.published()
    floor = max((v for t, v in chaos.published if t <= chaos.now() - 15.0), default=0)
    playing = {i: int(s.metrics.values.get("actor/weights_version", -1))
               for i, s in monitor.components("actor").items() if s.age_s < 15.0}
    for child in [ch for ch in sup.children if ch.name in chaos.actors]:
        sup.stop(child)  # SIGTERM: the actor says what it spooled and exits
    time.sleep(1.0)
    finished = {a: books.finished(a) for a in chaos.actors}
    spooled = {a: books.spooled(a) for a in chaos.actors}
    stored_list = books.stored_ids()
    stored = set(stored_list)
    every = [i for ids in finished.values() for i in ids]
    lost = sorted(set(every) - stored - set().union(*spooled.values()))
    with chaos._lock:
        versions = list(chaos.versions)
    identities = sorted({ident for _, ident, _, _ in versions})
    backwards = [(a, b) for (_, i1, _, a), (_, i2, _, b) in zip(versions, versions[1:]) if i1 == i2 and b < a]
    record_backwards = [(a, b) for (_, a), (_, b) in zip(chaos.published, chaos.published[1:]) if b < a]
    memory = {}
    for actor, samples in chaos.rss.items():
        calm = [mb for _, mb, frozen in samples if not frozen]
        stalled = [mb for _, mb, frozen in samples if frozen]
        memory[actor] = {"max_mb": round(max(calm + stalled, default=0.0), 1),
                         "max_calm_mb": round(max(calm, default=0.0), 1),
                         "max_while_learner_frozen_mb": round(max(stalled, default=0.0), 1)}
    return {
        "episodes_finished": len(every), "episodes_stored": len(stored_list),
        "stored_from_the_ledgers": len(set(every) & stored), "still_spooled": sum(map(len, spooled.values())),
        "lost": len(lost), "lost_ids": lost[:20], "stored_twice": len(stored_list) - len(stored),
        "duplicates_dropped_by_the_replay": int(chaos.duplicates),
        "ledger_repeats": len(every) - len(set(every)),
        "versions_published": latest, "weights_messages_seen": len(versions), "learner_identities": identities,
        "learner_starts": max((boot for _, _, boot, _ in versions), default=0),
        "versions_backwards": backwards + record_backwards,
        "recent_version_floor": floor, "actors_playing": playing, "memory": memory,
        "min_gap_s": c.min_gap_s, "rogue": rogue_books(chaos, sup, stored_list),
    }


def rogue_books(chaos: Chaos, sup: Supervisor, stored: list[str]) -> dict:
    """What the rogue sent and what came of it: nothing of it stored, every id it squatted
    still holding its contents, no restart that no fault explains, no decoder's or handler's
    fault in any log."""
    rogue = chaos.rogue
    if rogue is None:
        return {}
    faults = Counter(f.target for f in chaos.faults if f.injected_s is not None)
    router_faults = faults["router"]
    unexplained = {c.name: c.restarts for c in sup.children
                   if c.restarts > faults[c.name] + router_faults + (1 if c.name == "learner" else 0)}
    faulted = [str(log) for log in sorted(chaos.run.root.glob("logs/*.log"))
               if any(tag in log.read_text(errors="replace") for tag in ("decoder_fault", "handler_fault"))]
    return {"sent": dict(rogue.sent), "bursts_left": len(rogue.moments), "squatted": len(rogue.squatted),
            "squatted_altered": rogue.altered(), "rogue_episodes_stored": sum(".rogue." in i for i in stored),
            "restarts_no_fault_explains": unexplained, "logs_with_faults": faulted}


def judge(report: dict, chaos: Chaos) -> dict[str, bool]:
    b = report["books"]
    kinds_done = {f["kind"] for f in report["faults"] if f["injected_s"] is not None and not f["note"]}
    memory_ok = all(m["max_while_learner_frozen_mb"] <= 1.25 * m["max_calm_mb"] + 64
                    for m in b["memory"].values() if m["max_while_learner_frozen_mb"])
    return {
        "every fault was injected as planned": all(f["injected_s"] is not None and not f["note"]
                                                   for f in report["faults"]),
        "every fault was recovered from": all(f["recovered_s"] is not None for f in report["faults"]),
        "every kind of fault was injected": kinds_done == set(KINDS) or len(report["faults"]) < len(KINDS),
        "no episode was lost": b["lost"] == 0 and b["episodes_finished"] > 0,
        "no episode was stored twice": b["stored_twice"] == 0,
        "the replay dropped the copies each freeze provoked": all(
            f["copies"] is not None and f["copies"] > 0 for f in report["faults"]
            if f["kind"] == "stall-replay" and f["resendable"]),
        "versions never went backwards": not b["versions_backwards"],
        "one learner identity": len(b["learner_identities"]) == 1,
        "every actor ended on a recent version": len(b["actors_playing"]) == len(chaos.actors) and all(
            v >= b["recent_version_floor"] for v in b["actors_playing"].values()),
        "actors' memory stayed bounded while the learner was frozen": memory_ok,
        "no process was left running": not report["left_running"],
        **({} if not b.get("rogue") else {
            "nothing the rogue sent was stored, and no id it squatted changed":
                b["rogue"]["rogue_episodes_stored"] == 0 and not b["rogue"]["squatted_altered"],
            "no restart was caused by a message": not b["rogue"]["restarts_no_fault_explains"],
            "no decoder or handler fault was logged": not b["rogue"]["logs_with_faults"],
            "no actor took the forged version": all(v < MAX_VERSION for v in b["actors_playing"].values())}),
    }


def print_report(report: dict) -> None:
    print("\nfaults:")
    for f in report["faults"]:
        rec = "not recovered" if f["recovery_s"] is None else f"recovered in {f['recovery_s']:.1f} s"
        copies = f" ({f['resendable']} episodes finished early in the freeze; the replay dropped {f['copies']} " \
            "copies)" if f["kind"] == "stall-replay" and f["resendable"] is not None else ""
        print(f"  {f['kind']:13} {f['target']:8} at {f['injected_s'] or 0:6.1f} s: {rec}{copies} {f['note']}")
    b = report["books"]
    if b:
        print(f"books: {b['episodes_finished']} episodes finished, {b['stored_from_the_ledgers']} of them stored, "
              f"{b['still_spooled']} still spooled, lost {b['lost']}; {b['episodes_stored']} stored in all, "
              f"stored twice {b['stored_twice']}, duplicates dropped by the replay "
              f"{b['duplicates_dropped_by_the_replay']}")
        print(f"versions: {b['versions_published']} published by {len(b['learner_identities'])} learner identity "
              f"over {b['learner_starts']} starts, backwards {len(b['versions_backwards'])}; actors on "
              f"{b['actors_playing']} (recent: >= {b['recent_version_floor']})")
        print("memory: " + ", ".join(f"{a} max {m['max_calm_mb']:.0f} MB, {m['max_while_learner_frozen_mb']:.0f} MB "
                                     "while the learner was frozen" for a, m in b["memory"].items()))
        rogue = b.get("rogue") or {}
        if rogue:
            print(f"rogue: sent {sum(rogue['sent'].values())} messages "
                  f"({', '.join(f'{k} {v}' for k, v in sorted(rogue['sent'].items()))}); "
                  f"{rogue['rogue_episodes_stored']} of its episodes stored, {len(rogue['squatted_altered'])} of the "
                  f"{rogue['squatted']} ids it squatted changed, restarts no fault explains: "
                  f"{rogue['restarts_no_fault_explains'] or 'none'}")
    print(f"left running: {report['left_running'] or 'nothing'}")
    for problem in report["problems"]:
        print(f"  [FAILED] {problem}")
    for name, ok in report["checks"].items():
        print(f"  [{'ok' if ok else 'FAILED'}] {name}")
    print(f"tat chaos: {'passed' if all(report['checks'].values()) and not report['problems'] else 'FAILED'}")
