"""The VS Code client (editors/vscode/extension.js) run under Node with stand-ins for `vscode` and
`vscode-languageclient/node` (no npm install is possible here): it starts `<bpc.serverPath> lsp`
over stdio for `bp` files, passes the `bpc.*` settings as initialization options and syncs the `bpc`
section; without the client library it warns and stays a highlighter.  Skipped without `node`."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from bpc.lsp.settings import Settings

ROOT = Path(__file__).resolve().parent.parent
VSCODE = ROOT / "editors" / "vscode"

HARNESS = r"""
const Module = require("module");
const withClient = process.argv[2] === "client";
const seen = { warnings: [], errors: [], commands: [], clients: [], stopped: 0 };
const handlers = {};
const settings = { serverPath: "/venv/bin/bpc", set: { FRONT: 0.3 }, checkOnSave: true, checkTimeout: 7, debounce: 0.2 };
const vscode = {
  workspace: { getConfiguration: (section) => ({ get: (k) => (section === "bpc" ? settings[k] : undefined) }) },
  window: { showWarningMessage: (m) => seen.warnings.push(m), showErrorMessage: (m) => seen.errors.push(m) },
  commands: { registerCommand: (name, fn) => { seen.commands.push(name); handlers[name] = fn; return {}; } },
};
class LanguageClient {
  constructor(id, name, server, client) { seen.client = { id, name, server, client }; seen.clients.push(server.command); }
  async start() { seen.started = true; }
  async stop() { seen.stopped += 1; }
}
const lc = { LanguageClient, TransportKind: { stdio: 0 } };
const load = Module._load;
Module._load = function (request, parent, isMain) {
  if (request === "vscode") return vscode;
  if (request === "vscode-languageclient/node") {
    if (withClient) return lc;
    const err = new Error("Cannot find module 'vscode-languageclient/node'"); err.code = "MODULE_NOT_FOUND"; throw err;
  }
  return load.apply(this, arguments);
};
const ext = require(process.argv[1]);
ext.activate({ subscriptions: [] }).then(async () => {
  if (withClient) {           // a changed serverPath, then the restart command: a new client for it
    settings.serverPath = "/other/bpc";
    await handlers["bpc.restartServer"]();
  }
  console.log(JSON.stringify(seen));
});
"""


def activate(with_client: bool) -> dict:  # type: ignore[type-arg]
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed")
    proc = subprocess.run([node, "-e", HARNESS, str(VSCODE / "extension.js"), "client" if with_client else "none"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_the_client_starts_bpc_lsp_with_the_settings_and_restarts_with_new_ones() -> None:
    seen = activate(True)
    assert seen["started"] and not seen["warnings"] and not seen["errors"]
    c = seen["client"]
    assert c["server"] == {"command": "/other/bpc", "args": ["lsp"], "transport": 0}
    assert seen["clients"] == ["/venv/bin/bpc", "/other/bpc"] and seen["stopped"] == 1
    assert c["client"]["documentSelector"] == [{"scheme": "file", "language": "bp"}]
    assert c["client"]["initializationOptions"] == {"bpc": {"set": {"FRONT": 0.3}, "checkOnSave": True,
                                                            "checkTimeout": 7, "debounce": 0.2}}
    assert c["client"]["synchronize"] == {"configurationSection": "bpc"}
    assert seen["commands"] == ["bpc.restartServer"]


def test_without_the_client_library_it_warns_and_only_highlights() -> None:
    seen = activate(False)
    assert "client" not in seen and "npm install" in seen["warnings"][0]


def test_the_manifest_declares_what_the_client_reads() -> None:
    pkg = json.loads((VSCODE / "package.json").read_text())
    assert pkg["main"] == "./extension.js" and pkg["activationEvents"] == ["onLanguage:bp"]
    props = pkg["contributes"]["configuration"]["properties"]
    assert set(props) == {"bpc.serverPath", "bpc.set", "bpc.checkOnSave", "bpc.checkTimeout", "bpc.debounce"}
    defaults = Settings()
    assert props["bpc.serverPath"]["default"] == "bpc"
    assert (props["bpc.checkOnSave"]["default"], props["bpc.checkTimeout"]["default"], props["bpc.debounce"]["default"]) \
        == (defaults.check_on_save, defaults.check_timeout, defaults.debounce)
    assert "vscode-languageclient" in pkg["dependencies"]
    assert [c["command"] for c in pkg["contributes"]["commands"]] == ["bpc.restartServer"]
