LINES = [(0,1,2),(3,4,5),(6,7,8),(0,3,6),(1,4,7),(2,5,8),(0,4,8),(2,4,6)]
out = []
w = out.append
w("""# Tic-tac-toe: X plays anywhere, O plays by priorities (win, block, fork defence, centre, corner,
# anything).  The requirement: X never wins.  `bpc check` proves it over every game X can play.
strategy priority
event X(sq: int 0..8)
event O(sq: int 0..8)
event XWin
event OWin
event Draw

# a square is taken once
scenario Square(s: 0..8) {
  wait X(s), O(s)
  block X(s), O(s)
}

# X moves first, then the players alternate
scenario Turns {
  loop {
    wait X block O
    wait O block X
  }
}

# the game ends with a win or a draw: no move after it
scenario GameOver {
  wait XWin, OWin, Draw
  block X, O, XWin, OWin, Draw
}

scenario XPlayer(s: 0..8) { request X(s) wait OWin, XWin, Draw }
scenario OPlayer(s: 0..8) { request O(s) wait OWin, XWin, Draw }

scenario DrawAfterNine {
  repeat 9 { wait X, O }
  request Draw priority 50
}

# the requirement
scenario XNeverWins {
  wait XWin
  assert false, "X wins"
}
""")
for k, (a, b, c) in enumerate(LINES):
    for p in "XO":
        w(f"scenario {p}Line{k} {{\n  repeat 3 {{ wait {p}({a}), {p}({b}), {p}({c}) }}\n  request {p}Win priority 100\n}}\n")
# O's strategy
end = "wait OWin, XWin, Draw"
for k, (a, b, c) in enumerate(LINES):
    for t, (u, v) in ((a, (b, c)), (b, (a, c)), (c, (a, b))):
        w(f"scenario OWinAt{k}_{t} {{\n  repeat 2 {{ wait O({u}), O({v}) }}\n  request O({t}) priority 40 {end}\n}}\n")
        w(f"scenario OBlockAt{k}_{t} {{\n  repeat 2 {{ wait X({u}), X({v}) }}\n  request O({t}) priority 30 {end}\n}}\n")
# O blocks a fork: X holds one square of each of two lines that cross on the square t, and O holds
# none of either line; O stops caring as soon as it plays in one of them
seen = set()
for i, L1 in enumerate(LINES):
    for L2 in LINES[i + 1:]:
        common = set(L1) & set(L2)
        if len(common) != 1:
            continue
        t = common.pop()
        mine = sorted(set(L1) | set(L2))
        gone = ", ".join(f"O({q})" for q in mine)
        for x1 in L1:
            for x2 in L2:
                if t in (x1, x2) or (x1, x2, t) in seen:
                    continue
                seen.add((x1, x2, t))
                w(f"""scenario OForkAt{t}_{x1}_{x2} {{
  state none {{
    on {gone} -> off
    on X({x1}) -> one
    on X({x2}) -> other
  }}
  state one {{
    on {gone} -> off
    on X({x2}) -> go
  }}
  state other {{
    on {gone} -> off
    on X({x1}) -> go
  }}
  state go {{
    request O({t}) priority 20
    on {gone} -> off
    on OWin, XWin, Draw -> off
  }}
  state off {{ }}
}}
""")
# against two opposite corners an edge forces X to answer
for a, b in ((0, 8), (2, 6)):
    w(f"scenario OEdgeAgainst{a}_{b} {{\n  repeat 2 {{ wait X({a}), X({b}) }}\n  request O(1), O(3), O(5), O(7) priority 25 {end}\n}}\n")
# against the centre, corners first (a corner makes O's threats come first)
w("""scenario OCornersAgainstCentre {
  state idle {
    on X(4) -> go
  }
  state go {
    request O(0), O(2), O(6), O(8) priority 22
    on O(0), O(2), O(6), O(8) -> go
    on OWin, XWin, Draw -> off
  }
  state off { }
}
""")
w(f"scenario OCentre {{ request O(4) priority 10 {end} }}\n")
for s in (0, 2, 6, 8):
    w(f"scenario OCorner{s} {{ request O({s}) priority 5 {end} }}\n")
open("/tmp/ttt/ttt.bp", "w").write("\n".join(out))
