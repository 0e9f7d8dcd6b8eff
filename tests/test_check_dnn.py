"""`bpc check --dnn` (issue 16): the shipped Turtlebot agent decides which outputs its dnn can produce
per input class; a violation's DNN steps use an input the network was run on (and replay), a proof
holds for that network, a model that is not an MLP is refused, and without --dnn nothing changes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from bpc.cli import main
from bpc.verify.nn.network import load_mlp

ROOT = Path(__file__).resolve().parent.parent
AGENT = ROOT / "models" / "turtlebot" / "agent-10.pt"

HEADER = """environment turtlebot
enum Action {{ Forward, Left, Right }}
input event Observe(lidar: real[7] 0..1, heading: real 0..1, distance: real 0..2)
output event Act(action: Action, score: real 0..1)

dnn Policy: Observe -> Act {{
  model "{model}"
  select sample
}}
"""

OBSTACLE_AHEAD = """
rule ObstacleAhead {
  when Observe as o if min(o.lidar[2], o.lidar[3], o.lidar[4]) <= 0.22
  block Act(Forward)
}
"""

NEVER_FORWARD = """
property NeverForwardIntoObstacle {
  wait Observe as o
  if min(o.lidar[2], o.lidar[3], o.lidar[4]) <= 0.22 {
    wait Act as a
    assert a.action != Forward
  }
}
"""

# agent-10 never gives Forward a score under 0.2 when all three central rays read 0.22 or less
# (tests/test_nn_turtlebot.py): a black box may, so only the network proves this
FORWARD_CONFIDENT = """
property ForwardConfidentInFrontOfObstacle {
  wait Observe as o
  if max(o.lidar[2], o.lidar[3], o.lidar[4]) <= 0.22 {
    wait Act as a
    if a.action == Forward {
      assert a.score >= 0.2
    }
  }
}
"""


def _check(tmp_path: Path, body: str, *argv: str, model: Path = AGENT, capsys: pytest.CaptureFixture[str]
           ) -> tuple[int, dict]:
    path = tmp_path / "prog.bp"
    path.write_text(HEADER.format(model=model.as_posix()) + body, encoding="utf-8")
    capsys.readouterr()
    code = main(["check", str(path), "-q", "--json", *argv])
    return code, json.loads(capsys.readouterr().out)


def test_plain_agent_drives_forward_into_an_obstacle_on_a_real_input(tmp_path: Path,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    code, doc = _check(tmp_path, NEVER_FORWARD, "--dnn", capsys=capsys)
    assert code == 1 and doc["dnn"]["mode"] == "dnn-aware"
    use = doc["dnn"]["dnns"][0]
    assert use["used"] and use["sha256"] == load_mlp(AGENT).sha256 and use["unknown"] == 0
    v = doc["violations"][0]
    assert v["kind"] == "assertion" and v["replay"]["reproduced"] and not v["possibly_spurious"]
    step = next(n for n in v["dnn"] if n["proved"])
    obs, act = v["trace"][step["step"] - 1], v["trace"][step["step"]]
    x = np.array([*obs["payload"]["lidar"], obs["payload"]["heading"], obs["payload"]["distance"]], dtype=np.float32)
    assert min(x[2:5]) <= 0.22 and act["payload"]["action"] == "Forward"
    assert step["input"]["lidar"] == obs["payload"]["lidar"]      # the trace shows the network's input
    scores = load_mlp(AGENT).torch_outputs(x[None])[0]     # the real agent on the trace's input
    assert abs(scores[0] - act["payload"]["score"]) < 1e-6


def test_obstacle_ahead_is_proved_with_the_network(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, doc = _check(tmp_path, OBSTACLE_AHEAD + NEVER_FORWARD, "--dnn", capsys=capsys)
    assert code == 0 and doc["result"] == "ok" and doc["dnn"]["dnns"][0]["used"]


def test_network_proves_what_a_black_box_cannot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, doc = _check(tmp_path, FORWARD_CONFIDENT, capsys=capsys)
    assert code == 1 and "dnn" not in doc          # a black box may score Forward below 0.2
    code, doc = _check(tmp_path, FORWARD_CONFIDENT, "--dnn", "--dnn-timeout", "4", capsys=capsys)
    assert code == 0, doc["violations"]     # undecided queries of the other class keep outputs it never asserts on
    use = doc["dnn"]["dnns"][0]
    assert use["unsat"] > 0
    front = next(c for c in use["classes"] if "max(lidar[2], lidar[3], lidar[4]) <= 0.22" in c["input"])
    low = [o for o in front["outputs"] if "Act(Forward; score < 0.2)" in o["outputs"]]
    assert low and all(o["verdict"] == "unsat" and not o["producible"] for o in low)
    _sampling_agrees(use, AGENT)


def _sampling_agrees(use: dict, model: Path, activation: str | None = None) -> None:
    """Dense sampling never contradicts an unsat of FORWARD_CONFIDENT's table: the torch scores of
    random inputs of each class fall in a choice the check kept (this also pins the literal ->
    threshold and the label -> output index mappings)."""
    net = load_mlp(model, activation=activation)
    rng = np.random.default_rng(1)
    x = (rng.random((20000, 9)) * np.array([1.0] * 8 + [2.0])).astype(np.float32)
    x[:10000, 2:5] *= 0.22                                     # half of them in front of an obstacle
    y = net.torch_outputs(x)
    by_class = {c["input"]: {o["outputs"]: o["verdict"] for o in c["outputs"]} for c in use["classes"]}
    for xi, yi in zip(x, y, strict=True):
        cls = f"Observe(max(lidar[2], lidar[3], lidar[4]) {'<=' if max(xi[2:5]) <= 0.22 else '>'} 0.22)"
        words = ", ".join(f"Act({a}; score {'<' if s < 0.2 else '>='} 0.2)"
                          for a, s in zip(("Forward", "Left", "Right"), yi, strict=True))
        assert by_class[cls][words] != "unsat", (xi, yi)


def test_without_dnn_the_report_is_the_black_box_one(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, doc = _check(tmp_path, NEVER_FORWARD, capsys=capsys)
    assert code == 1 and "dnn" not in doc
    assert any("may output" in a for a in doc["violations"][0]["replay"].get("assumptions", []))


def test_a_model_that_is_not_an_mlp_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    model = tmp_path / "conv.pt"
    torch.save(torch.nn.Conv1d(1, 3, 9).state_dict(), model)
    code, doc = _check(tmp_path, NEVER_FORWARD, "--dnn", model=model, capsys=capsys)
    assert code == 2 and doc["result"] == "error"
    assert "--dnn" in doc["error"] and "conv.pt" in doc["error"]
    code, doc = _check(tmp_path, NEVER_FORWARD, model=model, capsys=capsys)   # the black box never loads it
    assert code == 1


def test_dnn_timeout_needs_dnn(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, doc = _check(tmp_path, NEVER_FORWARD, "--dnn-timeout", "5", capsys=capsys)
    assert code == 2 and "--dnn-timeout needs --dnn" in doc["error"]


def test_an_undecided_query_keeps_the_output_and_marks_the_trace(tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    """At a per-query time too short to prove anything, the unsat queries stay unknown: the outputs
    are kept (sound) and the violation resting on one is possibly spurious (exit 3), never definite."""
    code, doc = _check(tmp_path, FORWARD_CONFIDENT, "--dnn", "--dnn-timeout", "0.001", capsys=capsys)
    assert code == 3 and doc["verdict"] == "possibly-spurious"
    v = doc["violations"][0]
    assert v["possibly_spurious"] and any(not n["proved"] for n in v["dnn"])
    assert doc["dnn"]["dnns"][0]["unknown"] > 0


def test_the_global_timeout_stops_the_queries_with_exit_3(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    guarded = (ROOT / "rules" / "turtlebot" / "guarded.bp").read_text(encoding="utf-8")
    path = tmp_path / "guarded.bp"
    path.write_text(guarded.replace('"models/turtlebot/agent-10.pt"', f'"{AGENT.as_posix()}"'), encoding="utf-8")
    capsys.readouterr()
    code = main(["check", str(path), "-q", "--json", "--dnn", "--timeout", "2"])
    doc = json.loads(capsys.readouterr().out)
    assert code == 3 and doc["result"] == "incomplete" and doc["bound"]["reason"] == "timeout"
    assert "--dnn" in doc["bound"]["phase"]
    done = doc["stats"]["dnn"]["dnns"][0]
    assert 0 < done["queries"] < 210 and done["sha256"] == load_mlp(AGENT).sha256


def test_the_cache_answers_a_re_check(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cache = tmp_path / "cache"
    code, first = _check(tmp_path, NEVER_FORWARD, "--dnn", "--dnn-cache", str(cache), capsys=capsys)
    assert code == 1 and (cache / "nn-cache.json").is_file() and first["dnn"]["dnns"][0]["cached"] == 0
    code, again = _check(tmp_path, NEVER_FORWARD, "--dnn", "--dnn-cache", str(cache), capsys=capsys)
    use = again["dnn"]["dnns"][0]
    assert code == 1 and use["cached"] == use["queries"] == first["dnn"]["dnns"][0]["queries"]
    assert again["violations"][0]["trace"] == first["violations"][0]["trace"]


def test_a_tanh_network_gets_sound_bounds(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A tanh classifier: the engine has bounds but no exact leaf, so the report says so; every sat
    still replays, and what is not decided stays (never a wrong proof)."""
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(9, 8), torch.nn.Tanh(), torch.nn.Linear(8, 3))
    model = tmp_path / "tanh.pt"
    torch.save(net.state_dict(), model)
    body = "\n".join(["dnn Policy: Observe -> Act {", f'  model "{model.as_posix()}"', "  select sample",
                      "  activation tanh", "}"])
    header = HEADER.format(model=model.as_posix()).split("dnn Policy")[0]
    path = tmp_path / "tanh.bp"
    path.write_text(header + body + FORWARD_CONFIDENT, encoding="utf-8")
    capsys.readouterr()
    code = main(["check", str(path), "-q", "--json", "--dnn", "--dnn-timeout", "2"])
    doc = json.loads(capsys.readouterr().out)
    use = doc["dnn"]["dnns"][0]
    assert use["used"] and not use["exact"] and use["queries"] > 0
    for v in doc["violations"]:
        assert v["possibly_spurious"] or (v["replay"]["reproduced"] and all(n["proved"] for n in v["dnn"]))
    _sampling_agrees(use, model, activation="tanh")
    assert code in (0, 1, 3) and use["sat"] + use["unsat"] + use["unknown"] == use["queries"]


def _tamper(cache: Path, edit: object) -> None:
    """Apply ``edit(key, entry)`` to every entry of the cache file, digests left as they were."""
    path = cache / "nn-cache.json"
    data = json.loads(path.read_text(encoding="utf-8"))
    for k, e in data["answers"].items():
        edit(k, e)  # type: ignore[operator]
    path.write_text(json.dumps(data), encoding="utf-8")


def test_a_tampered_cache_is_solved_again_never_trusted(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Every sat answer rewritten as unsat (the digests not recomputed) would be a false proof if
    trusted: each entry is dropped with a warning, solved again, and the violation is still found."""
    cache = tmp_path / "cache"
    code, first = _check(tmp_path, NEVER_FORWARD, "--dnn", "--dnn-cache", str(cache), capsys=capsys)
    assert code == 1

    def to_unsat(_: str, e: dict) -> None:
        if e["answer"]["verdict"] == "sat":
            e["answer"].update(verdict="unsat", witness=None, outputs=None)

    _tamper(cache, to_unsat)
    path = tmp_path / "prog.bp"
    capsys.readouterr()
    code = main(["check", str(path), "-q", "--json", "--dnn", "--dnn-cache", str(cache)])
    out = capsys.readouterr()
    again = json.loads(out.out)
    use, before = again["dnn"]["dnns"][0], first["dnn"]["dnns"][0]
    assert code == 1 and again["violations"][0]["trace"] == first["violations"][0]["trace"]
    assert use["sat"] == before["sat"] and use["unsat"] == before["unsat"] and use["cached"] == before["unsat"]
    assert "did not verify" in out.err and "checksum" in out.err
    assert any("did not verify" in w for w in again["dnn"]["cache_warnings"])


def test_a_tampered_unsat_entry_is_solved_again(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The proof that rests on the network: an unsat entry edited (digest stale) is re-solved and the
    proof is the same as without a cache."""
    _, plain = _check(tmp_path, FORWARD_CONFIDENT, "--dnn", capsys=capsys)
    cache = tmp_path / "cache"
    _check(tmp_path, FORWARD_CONFIDENT, "--dnn", "--dnn-cache", str(cache), capsys=capsys)

    def touch_unsat(_: str, e: dict) -> None:
        if e["answer"]["verdict"] == "unsat":
            e["answer"]["boxes"] += 1

    _tamper(cache, touch_unsat)
    code, again = _check(tmp_path, FORWARD_CONFIDENT, "--dnn", "--dnn-cache", str(cache), capsys=capsys)
    assert plain["exit_code"] == code == 0 and again["verdict"] == plain["verdict"]
    use = again["dnn"]["dnns"][0]
    ref = plain["dnn"]["dnns"][0]
    assert use["cached"] == use["sat"] == ref["sat"]        # only the sat entries came from the cache
    assert use["unsat"] + use["unknown"] == ref["unsat"] + ref["unknown"]   # the rest solved again


def test_a_forged_witness_is_replayed_and_dropped(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A sat entry with a consistent digest but a witness outside its class: the torch replay refuses
    it, the query is solved again (so a sat answer from the cache always has a real witness)."""
    from bpc.verify.nn.cache import entry_digest, file_checksum

    cache = tmp_path / "cache"
    _, first = _check(tmp_path, NEVER_FORWARD, "--dnn", "--dnn-cache", str(cache), capsys=capsys)
    path = cache / "nn-cache.json"
    data = json.loads(path.read_text(encoding="utf-8"))
    for k, e in data["answers"].items():
        if e["answer"]["verdict"] == "sat":
            e["answer"]["witness"] = [5.0] * len(e["answer"]["witness"])    # outside every declared domain
            e["digest"] = entry_digest(k, e["answer"])
    data["checksum"] = file_checksum(data["answers"])
    path.write_text(json.dumps(data), encoding="utf-8")
    capsys.readouterr()
    code = main(["check", str(tmp_path / "prog.bp"), "-q", "--json", "--dnn", "--dnn-cache", str(cache)])
    out = capsys.readouterr()
    again = json.loads(out.out)
    assert code == 1 and "did not replay" in out.err
    assert again["dnn"]["dnns"][0]["cached"] == first["dnn"]["dnns"][0]["unsat"]
    assert again["violations"][0]["trace"] == first["violations"][0]["trace"]


def test_a_truncated_cache_warns_and_works(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cache = tmp_path / "cache"
    _, first = _check(tmp_path, NEVER_FORWARD, "--dnn", "--dnn-cache", str(cache), capsys=capsys)
    path = cache / "nn-cache.json"
    text = path.read_text(encoding="utf-8")
    path.write_text(text[: len(text) // 2], encoding="utf-8")
    capsys.readouterr()
    code = main(["check", str(tmp_path / "prog.bp"), "-q", "--json", "--dnn", "--dnn-cache", str(cache)])
    out = capsys.readouterr()
    again = json.loads(out.out)
    assert code == 1 and "bpc: warning: --dnn-cache:" in out.err and "not read" in out.err
    assert again["dnn"]["dnns"][0]["cached"] == 0
    assert again["violations"][0]["trace"] == first["violations"][0]["trace"]
    assert json.loads(path.read_text(encoding="utf-8"))["version"] == 2     # rewritten whole


def _bound(tmp_path: Path, mode: str, body: str, model: Path = AGENT) -> Path:
    path = tmp_path / "bound.bp"
    path.write_text(HEADER.format(model=model.as_posix()).replace("  select sample\n", f"  select sample\n  check {mode}\n")
                    + body, encoding="utf-8")
    return path


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, dict, str]:
    capsys.readouterr()
    code = main(["check", *argv, "-q", "--json"])
    out = capsys.readouterr()
    return code, json.loads(out.out), out.err


def test_check_network_in_the_binding_makes_the_check_dnn_aware(tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    """`check network` makes the proof only the network gives the default; `--no-dnn` overrides it."""
    path = _bound(tmp_path, "network", FORWARD_CONFIDENT)
    code, doc, _ = _run(capsys, str(path))
    assert code == 0 and doc["dnn"]["mode"] == "dnn-aware" and doc["dnn"]["dnns"][0]["used"]
    code, doc, _ = _run(capsys, str(path), "--no-dnn")
    assert code == 1 and "dnn" not in doc and doc["violations"][0]["kind"] == "assertion"
    code, doc, _ = _run(capsys, str(path), "--no-dnn", "--dnn-timeout", "3")
    assert code == 2 and "--dnn-timeout cannot be combined with --no-dnn" in doc["error"]
    code, doc, _ = _run(capsys, str(path), "--dnn", "--no-dnn")
    assert code == 2 and "contradict" in doc["error"]


def test_check_blackbox_keeps_the_dnn_a_black_box_under_dnn(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    path = _bound(tmp_path, "blackbox", FORWARD_CONFIDENT)
    code, doc, _ = _run(capsys, str(path))
    assert code == 1 and "dnn" not in doc
    code, doc, _ = _run(capsys, str(path), "--dnn")
    assert code == 2 and "check blackbox" in doc["error"]


def test_a_bad_check_mode_and_an_unreadable_network_are_errors_at_the_binding(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _bound(tmp_path, "netwrok", NEVER_FORWARD)
    code, doc, _ = _run(capsys, str(path))
    d = doc["diagnostics"][0]
    assert code == 2 and d["message"] == "`check netwrok` is not a check mode" and d["span"]["line"] == 9
    assert any("network" in h for h in d["help"])
    scripted = tmp_path / "conv.pt"
    torch.jit.script(torch.nn.Sequential(torch.nn.Conv1d(1, 1, 3))).save(str(scripted))
    path = _bound(tmp_path, "network", NEVER_FORWARD, model=scripted)
    capsys.readouterr()
    code = main(["check", str(path), "-q"])
    err = capsys.readouterr().err
    assert code == 2 and f"{path}:9:3: error[dnn-check]: dnn `Policy` says `check network`" in err
    assert "help:" in err and "--no-dnn" in err
    code = main(["check", str(path), "-q", "--no-dnn"])
    assert code == 1


def test_check_mode_round_trips_through_fmt(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _bound(tmp_path, "network", NEVER_FORWARD)
    capsys.readouterr()
    assert main(["fmt", str(path)]) == 0
    out = capsys.readouterr().out
    assert "  check network\n" in out
    again = tmp_path / "again.bp"
    again.write_text(out, encoding="utf-8")
    assert main(["fmt", "--check", str(again)]) == 0
