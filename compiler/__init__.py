"""The compiler: `.bp` source -> AST -> checked program -> transition systems (IR)."""
