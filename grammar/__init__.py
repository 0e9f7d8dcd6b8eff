"""The `.bp` grammar (bp.lark) and its LALR parser."""

from .parser import grammar_text, parse_tree, parser, raw_tokens

__all__ = ["grammar_text", "parse_tree", "parser", "raw_tokens"]
