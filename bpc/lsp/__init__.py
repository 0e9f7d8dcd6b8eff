"""`bpc lsp`: the language server (docs/editors.md).

The modules, from the bottom up: :mod:`.index` (the symbols of a program and every place each is
named, from the AST's spans), :mod:`.analysis` (one document's front end: diagnostics, the checked
program, its index), :mod:`.settings` (the `--set` overrides and the server's options, from the client
and `bpc.toml`), :mod:`.incremental` (the parse, one declaration at a time), :mod:`.complete`
(completion in context), :mod:`.hover`, :mod:`.rename`, :mod:`.savecheck` (the model check on save,
in a separate process, cancellable and time-bounded), :mod:`.convert` (bpc's records as LSP types)
and :mod:`.server` (the pygls server wiring them up).  Only :mod:`.server` and :mod:`.convert`
import pygls / lsprotocol, so the rest is tested without an editor.
"""
