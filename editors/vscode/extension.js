// The bp extension's client: starts `bpc lsp` (the language server, docs/editors.md) over stdio for
// every `.bp` file and passes the `bpc.*` settings to it. Highlighting needs none of this (it is the
// TextMate grammar under syntaxes/); the client needs `vscode-languageclient`, installed by
// `npm install` in this folder.
"use strict";

const vscode = require("vscode");

let client;

function serverSettings(config) {
  return {
    set: config.get("set"),
    checkOnSave: config.get("checkOnSave"),
    checkTimeout: config.get("checkTimeout"),
    debounce: config.get("debounce"),
  };
}

// A client for the settings as they are now (so a restart picks up a changed `bpc.serverPath`).
async function start(lc) {
  const config = vscode.workspace.getConfiguration("bpc");
  const command = config.get("serverPath") || "bpc";
  const serverOptions = { command, args: ["lsp"], transport: lc.TransportKind.stdio };
  const clientOptions = {
    documentSelector: [{ scheme: "file", language: "bp" }],
    initializationOptions: { bpc: serverSettings(config) },
    synchronize: { configurationSection: "bpc" },
  };
  client = new lc.LanguageClient("bpc", "bpc language server", serverOptions, clientOptions);
  try {
    await client.start();
  } catch (err) {
    vscode.window.showErrorMessage(
      `bp: could not start \`${command} lsp\` (${err.message || err}). Set \`bpc.serverPath\` to the bpc ` +
        "program of the virtual environment bpc is installed in (with its lsp extra: pip install 'bpc[lsp]').");
  }
}

async function activate(context) {
  let lc;
  try {
    lc = require("vscode-languageclient/node");
  } catch (err) {
    vscode.window.showWarningMessage(
      "bp: highlighting only. Run `npm install` in the extension's folder for the language server " +
        "(diagnostics, hover, completion, check on save); see bpc's docs/editors.md.");
    return;
  }
  context.subscriptions.push(
    vscode.commands.registerCommand("bpc.restartServer", async () => {
      if (client) {
        await client.stop();
      }
      await start(lc);
    }));
  await start(lc);
}

function deactivate() {
  return client ? client.stop() : undefined;
}

module.exports = { activate, deactivate };
