#!/usr/bin/env python3
"""Rewrites the Figure 7 prose of the docs from the committed grid, after a resumed pass.

Every count, run list, gap and cost in docs/results.md's Figure 7 section (its table and five
bullets), performance.md's Figure 7 estimate, README.md and docs/data/README.md is rebuilt from
docs/data/figure7-game/runs.csv, and the sentences assert what they assume about the data (a
new kind of outcome stops the script rather than being misdescribed). With --log, the sweep's
log of one whole pass (15 runs, one per cell, of the run index after the last committed) adds
that pass's row to performance.md first.

    python3 scripts/figure7-prose.py --log sweep.log --session "a later session, same VM"
    python3 scripts/figure7-prose.py --check     # exit 1 if the docs differ from runs.csv

Only the standard library; run it after `offcomm report docs/data/figure7-game`.
"""
import argparse, csv, difflib, re, os, sys, math, itertools, statistics as st, textwrap, collections
from decimal import Decimal, ROUND_HALF_UP
ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
ap.add_argument('--log', help="the sweep's log of the pass to add a performance.md row for")
ap.add_argument('--session', help="the row's who and where, e.g. 'a later session, same VM'")
ap.add_argument('--lost', help="with a --log of the rest of a pass only: what became of its first runs' log "
                "(the row then gives the logged runs' cost and is left out of the per-pass figures)")
ap.add_argument('--check', action='store_true', help='write nothing; exit 1 if a file would change')
ap.add_argument('--out', help='write the files into this folder instead of in place')
ap.add_argument('--csv', help='runs.csv to read (default: the committed grid)')
args = ap.parse_args()
def _fail(kind, err, tb, _hook=sys.excepthook):
    if kind is AssertionError:  # an assumption that the data or the docs broke: say which
        import traceback
        at = traceback.extract_tb(tb)[-1]
        sys.exit(f'figure7-prose: line {at.lineno}: {at.line}' + (f'\n  {err}' if str(err) else '')
                 + '\n  (an assumption of the prose no longer holds: extend this script or write that sentence by hand)')
    _hook(kind, err, tb)
sys.excepthook = _fail
if bool(args.log) != bool(args.session): ap.error('--log and --session go together')
if args.lost and not args.log: ap.error('--lost needs --log')
if args.out and not os.path.isdir(args.out): ap.error(f'--out {args.out}: no such folder')
for flag, path in [('--log', args.log), ('--csv', args.csv)]:
    if path and not os.path.isfile(path): ap.error(f'{flag} {path}: no such file')
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CSV = args.csv or ROOT + '/docs/data/figure7-game/runs.csv'
REPORT = os.path.join(os.path.dirname(CSV), 'report.md')   # offcomm report's summary of the same runs
if not os.path.isfile(REPORT): ap.error(f'{REPORT}: no such file (run offcomm report on the folder of {CSV} first)')
_U = 'zero one two three four five six seven eight nine ten eleven twelve thirteen fourteen fifteen sixteen seventeen eighteen nineteen'.split()
_T = {2: 'twenty', 3: 'thirty', 4: 'forty', 5: 'fifty', 6: 'sixty', 7: 'seventy', 8: 'eighty', 9: 'ninety'}
def W(k): return _U[k] if k < 20 else _T[k // 10] + ('-' + _U[k % 10] if k % 10 else '')
def r(x, d=3): return str(Decimal(repr(x)).quantize(Decimal(1).scaleb(-d), ROUND_HALF_UP))
g2 = lambda x: r(x, 2)
def andlist(xs):
    xs = [str(x) for x in xs]; return xs[0] if len(xs) == 1 else ', '.join(xs[:-1]) + ' and ' + xs[-1]
def runs_of(xs): return ('run ' if len(xs) == 1 else 'runs ') + andlist(xs)
R = list(csv.DictReader(open(CSV)))
for x in R:
    for k in ('n', 'p', 'run', 'best_step', 'steps'): x[k] = int(x[k])
    x['accuracy'] = float(x['accuracy'])
keys = collections.Counter((x['n'], x['p'], x['method'], x['run']) for x in R)
assert max(keys.values()) == 1 and all(0 <= x['accuracy'] <= 1 for x in R)
F = [x for x in R if x['method'] == 'fit']; S = [x for x in R if x['method'] == 'scratch']
N = len(F); K = N // 15; assert N == 15 * K and len(S) == N, N
assert all(c == K for c in collections.Counter((x['n'], x['p']) for x in F).values())
assert {x['run'] for x in F} == set(range(K))
last = K - 1; OLDN = N - 15
cell = lambda L, n, p: sorted([x for x in L if x['n'] == n and x['p'] == p], key=lambda x: x['run'])
CELLS = sorted({(x['n'], x['p']) for x in F})
MAXS = 3000; SINCE = 15   # the step limit; the pass from which the prose counts what each pass added
cname = lambda x: f"n = {x['n']}, p = {x['p']}"
runref = lambda x: f"run {x['run']} of {cname(x)}"
reached = lambda x: f"{r(x['accuracy'])} after {x['steps']} steps"
stopped = lambda x: f"{runref(x)} at {reached(x)}"

# ---- figures ----
f90 = sum(x['accuracy'] >= .9 for x in F); s90 = sum(x['accuracy'] >= .9 for x in S)
s84 = [x for x in S if x['accuracy'] >= .84]; c84 = collections.Counter((x['n'], x['p']) for x in s84)
assert set(c84) - {(4, 8)} <= {(n, 4) for n in (2, 4, 6, 8, 10)}, c84
b84 = [x for x in s84 if x['n'] > 2]
n2miss = [x for x in R if x['n'] == 2 and x['accuracy'] < .9995]
assert all(x['method'] == 'scratch' for x in n2miss), n2miss
# the prose's thresholds: chance below 0.525 (the game's two actions); a scratch run stopped by the
# patience at 0.525-0.54 is 'just above' chance, any other above it an escape; fit below 0.6 failed
big = lambda x: x['n'] >= 6 and x['p'] >= 8
bigS = [x for x in S if big(x)]; bigF = [x for x in F if big(x)]
ch = [x for x in bigS if x['accuracy'] < .525]
near = [x for x in bigS if .525 <= x['accuracy'] < .54 and x['steps'] < MAXS]
esc = sorted([x for x in bigS if x['accuracy'] >= .525 and x not in near], key=lambda x: (x['n'], x['p'], x['run']))
fail = [x for x in F if x['accuracy'] < .6]
failcells = {(x['n'], x['p']) for x in fail}
L = [x for x in bigF if x['accuracy'] >= .6]
n10 = [x for x in F if x['n'] == 10]; n10fail = [x for x in fail if x['n'] == 10]
def mean_std(v):  # as launcher/src/report.rs mean_std computes them (f64 sums, n - 1)
    m = sum(v) / len(v); return m, math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1))
def gap(n, p):
    a, c = ([x['accuracy'] for x in cell(rows, n, p)] for rows in (F, S)); (ma, sa), (mc, sc) = mean_std(a), mean_std(c)
    g = ma - mc; return g, g / math.sqrt(sa ** 2 / len(a) + sc ** 2 / len(c)), sc
G = {c: gap(*c) for c in CELLS}
g68 = [G[c][0] for c in CELLS if c[0] in (6, 8) and c[1] >= 8]; g10 = [G[c] for c in CELLS if c[0] == 10 and c[1] >= 8]
assert len(g68) == 5 and len(g10) == 4

# ---- the pass, from the sweep log ----
cellof = lambda l: re.search(r'n = (\d+), p = (\d+)', l).groups()
perf = open(ROOT + '/docs/performance.md').read()
ROWRE = r'run (\d+) of all 15 cells \((\d+) in all[^|]*\| \d+ s, 2 at a time; the pass summed to (\d+) core-seconds, (\d+) per run'
PARTRE = r'run (\d+) of all 15 cells \((\d+) in all[^|]*\| \d+ s, 2 at a time; these [a-z]+ runs summed to'
if args.log:
    log = open(args.log).read()
    lines = [l for l in log.split('\n') if l.startswith('grid: [')]
    nl = len(lines)
    assert nl == 15 or (args.lost and 0 < nl < 15), f'{args.log}: {nl} runs, not one whole pass of 15 (or the rest of one, with --lost)'
    assert all(f', run {last}:' in l for l in lines), f'{args.log} is not the pass of run {last}'
    logged = {tuple(map(int, cellof(l))) for l in lines}
    assert len(logged) == nl, f'{args.log} repeats a cell'
    newfail = [x for x in fail if x['run'] == last and (x['n'], x['p']) in logged]   # the row tells the logged runs only
    assert not any(int(m[0]) == last for m in re.findall(ROWRE, perf) + re.findall(PARTRE, perf)), f'performance.md has a row for run {last} already'
    secs = [float(re.search(r'\((\d+) s, ', l).group(1)) for l in lines]
    steps = [sum(int(s) for s in re.findall(r'\((\d+) steps\)', l)) for l in lines]
    WALL = int(re.search(r'interrupted after (\d+) s', log).group(1))
    cs = int(sum(secs)); per = round(cs / nl)
    ms = sorted(1000 * s / t for s, t in zip(secs, steps)); msmed = r(st.median(ms), 0)
    lo_l = lines[secs.index(min(secs))]; hi_l = lines[secs.index(max(secs))]
    pl = perf.split('\n'); i = [k for k, l in enumerate(pl) if f'run {last - 1} of all 15 cells ({OLDN} in all' in l]; assert len(i) == 1
    lo_n, lo_p = cellof(lo_l); hi_n, hi_p = cellof(hi_l)
    early = (f"{W(len(newfail))} fit run{'s' if len(newfail) > 1 else ''} stopped early at chance, " + andlist(['at n = %d' % v for v in sorted({x['n'] for x in newfail})])) if newfail else 'no fit run stopped early at chance'
    whole = nl == 15
    row = (f"| the same command ({args.session}; resumed from {N - nl} runs, stopped with Ctrl-C) "
           + (f"| 15 runs x 2 methods: run {last} of all 15 cells ({N} in all, {W(K)} per cell)" if whole else
              f"| {nl} runs x 2 methods: the rest of run {last} of all 15 cells ({N} in all, {W(K)} per cell; {args.lost})")
           + "; the Ctrl-C came after the pass's 13th run, so its last two finished and none started after them "
           + (f"| {WALL} s, 2 at a time; the pass summed to {cs} core-seconds, {per} per run (" if whole else
              f"| {WALL} s, 2 at a time; these {W(nl)} runs summed to {cs} core-seconds, {per} per run, not a whole pass's figure (")
           + f"{int(min(secs))} s at n = {lo_n}{'' if lo_n == '2' else ', p = ' + lo_p} to {int(max(secs))} s at n = {hi_n}, p = {hi_p}; {early}; "
           f"a median {msmed} ms per training step of either method over the {W(nl) if not whole else 15} cells, {r(ms[0], 0)}-{r(ms[-1], 0)}) | nothing but editors |")
    pl.insert(i[0] + 1, row); perf = '\n'.join(pl)
    print(f'pass of run {last}: {WALL} s wall, {cs} core-seconds, {per} per run, median {msmed} ms per step')
# per-run cost of the full passes on the AMD EPYCs from 2026-12-24: runs 8-26 as their rows tell
# them (several formats), later passes from the rows this script writes
PASSES = [269, 309, 306, 337, 326, 346, 266, 329, 328, 356, 324, 337, 379, 525, 449, 414, 391, 605, 464]
# each pass's row, with how many fit runs stopped early at chance ('no', 'one', ...) and the median ms per
# training step where the row gives them (those this script writes)
ROWS = re.findall(ROWRE + r'(?:[^|]*?; ([a-z]+) fit runs? stopped early at chance)?(?:[^|]*? a median (\d+) ms per training step)?', perf)
later = sorted((int(m[0]), int(m[3])) for m in ROWS if int(m[0]) >= 27)
partial = {int(m[0]) for m in re.findall(PARTRE, perf)}   # passes only partly logged: not a per-pass figure
assert sorted([k for k, _ in later] + list(partial)) == list(range(27, K)), f'performance.md lacks the row of a pass among runs 27-{last}: give --log'
PASSES += [v for _, v in later]
STEPMS = {int(m[0]): int(m[5]) for m in ROWS if m[5]}
CHEAP = [269, 266]
BASE = [v for v in PASSES if v not in CHEAP]; lo_c, hi_c = min(BASE), max(BASE)
# the dearest full passes from 28 on, down to the first that had a fit run stop early at chance, while
# the dearest of all is among them
NOEARLY = {int(m[0]) for m in ROWS if m[4] == 'no'}
dear = list(itertools.takewhile(lambda k: k in NOEARLY, [k for k, _ in sorted(later, key=lambda kv: -kv[1])]))
if dear and dict(later)[dear[0]] != hi_c: dear = []
DEAR = (f"the {W(len(dear)) + ' ' if len(dear) > 1 else ''}dearest pass{'es' if len(dear) > 1 else ''}, {andlist([str(k) for k in sorted(dear)])}, "
        "had no fit run stop early at chance")
TENTH = 'a run stopped after 300 steps costs about a tenth of one that runs to 3000'
left = 1500 - N; hrs = lambda c, k: round(k * c / 7200)
print('runs per cell', K, 'f90', f90, 's90', s90, 's84', len(s84), dict(c84), 'chance', len(ch), 'near', len(near), 'esc', len(esc), 'learned', len(L), len(bigF), 'fail', len(fail), len(n10fail))

# ---- text ----
def para(t, bullet):
    if bullet:
        return textwrap.fill(t, 93, initial_indent='- ', subsequent_indent='  ', break_on_hyphens=False, break_long_words=False)
    return textwrap.fill(t, 93, break_on_hyphens=False, break_long_words=False)
def block_span(lines, anchor):
    hits = [i for i, l in enumerate(lines) if anchor in l]; assert len(hits) == 1, (anchor, hits)
    a = hits[0]
    while a > 0 and lines[a - 1].strip() and not lines[a].startswith('- ') and not lines[a - 1].startswith('|'): a -= 1
    b = a + 1
    while b < len(lines) and lines[b].strip() and not lines[b].startswith('- '): b += 1
    return a, b
def set_block(text, anchor, new, bullet):
    ls = text.split('\n'); a, b = block_span(ls, anchor)
    return '\n'.join(ls[:a] + para(new, bullet).split('\n') + ls[b:])
def sub_re(text, pat, new):
    joined_hits = re.findall(pat, text, flags=re.S); assert len(joined_hits) == 1, (pat, len(joined_hits))
    return re.sub(pat, new, text, flags=re.S)
def accs(xs): return andlist([r(x['accuracy']) for x in xs])

# results.md
res = open(ROOT + '/docs/results.md').read()
def edit_re(text, anchor, pat, repl, bullet):
    ls = text.split('\n'); a, b = block_span(ls, anchor)
    j = ' '.join(l.strip() for l in ls[a:b]); j = j[2:] if bullet else j
    assert len(re.findall(pat, j)) == 1, (anchor, pat)
    return '\n'.join(ls[:a] + para(re.sub(pat, repl, j), bullet).split('\n') + ls[b:])
res = edit_re(res, 'Figure 7 at 100 runs per cell, about', r'Its committed grid has [a-z-]+ runs per cell\.', f'Its committed grid has {W(K)} runs per cell.', True)
GRIDH = f'{hrs(lo_c, 1500)}-{hrs(hi_c, 1500)}'   # the whole grid's hours of two cores, as performance.md's estimate gives them
res = edit_re(res, 'Figure 7 at 100 runs per cell, about', r'about \d+-\d+ hours on both cores', f'about {GRIDH} hours on both cores', True)
res = edit_re(res, 'Figure 7 (10000 episodes, `figure7-game.toml`', r'measured with [a-z-]+ runs per cell so far', f'measured with {W(K)} runs per cell so far', True)
HIST = ("Figure 1's grid and settings (q = 2, the 15 cells, early stopping every 10 steps with a patience of 30 evaluations, at most 3000 steps) "
        "with 10000 training episodes instead of 1000 (1000 each for early stopping and the test, as before). A step costs about ten times Figure 1's, "
        f"23-1326 s per run here (both methods), so 100 runs per cell (the paper's size) is about {GRIDH} hours of two cores. "
        "The grid is committed in [`data/figure7-game/`](data/figure7-game/) and resumed from session to session as Figures 1 and 6 were ([data/README.md](data/README.md)). "
        f"It has **{W(K)} runs per cell** ({N} of the 1500: runs 0-{last} of every cell). "
        "One run per cell was measured first on 2026-12-20 (AMD EPYC with AVX-512, 6356 s in three parts, in `runs/`, not kept). "
        "The committed grid was started afresh on 2026-12-22 on an AMD EPYC without AVX-512 and has been resumed a pass or two at a time since, "
        "on an Intel Xeon with AVX-512 on 2026-12-23 and on AMD EPYCs with AVX-512 from 2026-12-24; "
        "each stint's machine, wall time and cost is a `figure7-game` row in [performance.md](performance.md). "
        "Every stint but four ended with Ctrl-C, which lets the two runs in flight finish, and from 2026-12-24 on it came after a pass's 13th run, so that each stint ends on whole passes. "
        "The first stint was killed, and the machines of the third and of two stints on 2026-12-24 in run 27's pass (the first six runs into it, the second before a run of its own had finished) were shut down under them: "
        "their runs in flight were lost, as a kill loses them, and the next resume redid them and finished run 27's pass. "
        "Three checks say the runs are what their seeds give. The grid's run 0 gave the one-run table of 2026-12-20 digit for digit in all 15 cells. "
        "Two of run 8's failed fit runs (n = 10, p = 16 and 20), rerun on the same VM in another folder that held the other eight runs of their cells (439 s on two cores), "
        "gave the same rows digit for digit, scratch's included. "
        "A fresh one-run grid of the three cells with n <= 4 on the Xeon (`--set grid.runs=1 --set 'grid.agents=[2, 4]'`, 312 s) matched the committed run 0 in every field "
        "but fit's at n = 4, p = 4: its best evaluation came at step 1030, not 1040, and it stopped at 1330, not 1340 (accuracy 1.000 both). "
        "So the CPUs' float kernels differ in the last digits, and the Xeon's runs are what the same seeds give there, not what the EPYC would have given digit for digit. "
        "Test accuracy, mean +- std over the runs, fit / scratch:")
res = set_block(res, "Figure 1's grid and settings (q = 2", HIST, False)
# the table: report.md's 3-decimal figures (mean_std above, formatted as Rust's {:.3} does),
# the std rounded again to 2
tab = ['| n \\ p | 4 | 8 | 12 | 16 | 20 |', '|---|---|---|---|---|---|']
def fm(v):
    m, sd = mean_std(v); return f"{m:.3f} +- {Decimal(f'{sd:.3f}').quantize(Decimal('0.01'), ROUND_HALF_UP)}"
def _report_agrees():  # report.md must be of this runs.csv: say so if it is stale
    rep = open(REPORT).read()
    for meth, L in (('fit', F), ('scratch', S)):
        for n, p in CELLS:
            v = [x['accuracy'] for x in cell(L, n, p)]; m, sd = mean_std(v)
            row = rep.split(f'**{meth}**')[1].split('**')[0].split(f'\n| {n} |')[1].split('\n')[0]
            assert f"{m:.3f} +- {sd:.3f} (n = {len(v)})" in row, \
                f'{meth} n = {n}, p = {p}: report.md differs from runs.csv (run offcomm report docs/data/figure7-game first)'
_report_agrees()
for n in (2, 4, 6, 8, 10):
    cs_ = []
    for p in (4, 8, 12, 16, 20):
        a = [x['accuracy'] for x in cell(F, n, p)]
        cs_.append(f"{fm(a)} / {fm([x['accuracy'] for x in cell(S, n, p)])}" if a else '')
    tab.append((f'| {n} | ' + ' | '.join(cs_) + ' |').replace('|  |', '| |').replace('|  |', '| |'))
ls = res.split('\n'); gi = ls.index('![Figure 7 grid](data/figure7-game/grid.png)')
e = gi - 1
while not ls[e].startswith('|'): e -= 1
s_ = e
while ls[s_ - 1].startswith('|'): s_ -= 1
assert e - s_ + 1 == 7 and ls[s_] == tab[0]
ls[s_:e + 1] = tab; res = '\n'.join(ls)
# bullet: what ten times the data changes
x48 = cell(S, 4, 8); l48 = [x for x in x48 if x['accuracy'] >= .84]; m48 = [x for x in x48 if .7 <= x['accuracy'] < .84]
col = andlist([f"{W(c84[(2, 4)])} of the {W(K)} runs at n = 2", f"{W(c84[(4, 4)])} of {W(K)} at n = 4"] + [f"{W(c84[(n, 4)])} at n = {n}" for n in (6, 8, 10)])
def escape_text():
    if not esc: return ''
    atl = [x for x in esc if x['steps'] >= MAXS]; pat = [x for x in esc if x['steps'] < MAXS]
    assert all(x['best_step'] >= 2800 for x in atl), atl
    out = [f"Of the other {W(len(esc))},"]
    bycell = collections.OrderedDict()
    for x in atl: bycell.setdefault((x['n'], x['p']), []).append(x)
    grp = andlist([f"{accs(xs)} ({cname(xs[0])}, {runs_of([x['run'] for x in xs])})" for xs in bycell.values()])
    parts = []
    if atl:
        parts.append(f"{W(len(atl))} stopped at the 3000-step limit still rising, their best evaluation at step {min(x['best_step'] for x in atl)}-{max(x['best_step'] for x in atl)}: {grp}")
    if pat:
        parts.append(f"{W(len(pat))} {'was' if len(pat) == 1 else 'were'} stopped by the patience: " + andlist([f"{stopped(x)} (its best evaluation at step {x['best_step']})" for x in pat]))
    return ' '.join(out) + ' ' + '; '.join(parts) + '.'
nearT = andlist([runref(x) for x in near]) + (' stopped just above it, at ' + andlist([reached(x) for x in near]) if near else '')
since_big = [x for x in bigS if x['run'] >= SINCE]; since_esc = [x for x in esc if x['run'] >= SINCE]
E = ("**What ten times the data changes.** Scratch learns where at 1000 episodes it did not, but only in the smallest state spaces: "
     f"{len(s84)} of its {N} runs reach 0.84-1.00, all in the column p = 4 ({col})"
     + (f" but {W(len(l48))} (n = 4, p = 8, {runs_of([x['run'] for x in l48])}: {accs(l48)}" + (f"; its {runs_of([x['run'] for x in m48])} reached {r(min(x['accuracy'] for x in m48))}-{r(max(x['accuracy'] for x in m48))}" if m48 else '') + ')' if l48 else '') + ". "
     + (f"{runs_of([x['run'] for x in n2miss]).capitalize()} at n = 2 stopped at {accs(n2miss)} after {andlist([x['steps'] for x in n2miss])} steps, the only runs of either method there that did not reach 1.000. " if n2miss else '')
     + f"Beyond n = 2 those runs trained {min(x['steps'] for x in b84)}-{max(x['steps'] for x in b84)} steps (at 1000 episodes scratch stopped after 489 on average): "
     "with more data its evaluation accuracy keeps rising within the patience and it escapes the plateau. So our Figure 1's scratch floor is partly the data size. "
     f"Wherever n >= 6 and p >= 8 scratch is at chance in {len(ch)} of its {len(bigS)} runs ({g2(min(x['accuracy'] for x in ch))}-{g2(max(x['accuracy'] for x in ch))})"
     + (f" and {nearT}" if near else '')
     + f"; the {len(since_big)} runs there of passes {SINCE}-{last} added {W(len(since_esc))} of the {W(len(esc))} escapes ({andlist([runref(x) for x in since_esc])}). "
     + escape_text())
res = set_block(res, '**What ten times the data changes.**', E, True)
# bullet: where we agree
f68fail = [x for x in fail if big(x) and x['n'] in (6, 8)]
A = ("**Where we agree with the paper.** Fitting the dataset communication degrades less than scratch as n and p grow: "
     f"fit reaches 0.9 or more in {f90} of the {N} runs, scratch in {s90}. "
     f"Wherever n >= 6 and p >= 8 fit learned in {len(L)} of the {len(bigF)} runs ({g2(min(x['accuracy'] for x in L))}-{g2(max(x['accuracy'] for x in L))}). "
     f"It is ahead by {g2(min(g68))} to {g2(max(g68))} in the five of those nine cells at n = 6 and 8, where all its runs learned"
     + (' but ' + andlist([runref(x) for x in f68fail]) if f68fail else '')
     + f", and by {g2(min(g for g, _, _ in g10))} to {g2(max(g for g, _, _ in g10))} in the four at n = 10, where the failures below pull its mean down "
     f"({r(min(z for _, z, _ in g10), 1)}-{r(max(z for _, z, _ in g10), 1)} standard errors of the difference).")
res = set_block(res, '**Where we agree with the paper.**', A, True)
# bullet: where fit fails
since_fail = sorted([x for x in fail if x['run'] >= SINCE], key=lambda x: (x['run'], x['n'], x['p']))
def failgroup(xs):
    byr = collections.OrderedDict()
    for x in xs: byr.setdefault((x['run'], x['n']), []).append(x)
    out = []
    for (run, n), ys in byr.items():
        ps = andlist([f"p = {y['p']}" for y in ys]); a = [r(y['accuracy']) for y in ys]; s = [str(y['steps']) for y in ys]
        at = ('both ' + a[0] if len(set(a)) == 1 and len(a) == 2 else andlist(a)) if len(a) > 1 else a[0]
        stp = (s[0] if len(set(s)) == 1 else andlist(s))
        out.append(f"run {run} of n = {n}, {ps} ({at} after {stp} steps)")
    return andlist(out)
percell = andlist([f"{runs_of([x['run'] for x in cell(n10fail, 10, p)])} of p = {p}" for p in (4, 8, 12, 16, 20) if cell(n10fail, 10, p)])
other = sorted([x for x in fail if x['n'] != 10], key=lambda x: (x['n'], x['p'], x['run']))
low_in_fc = sorted([x for x in F if (x['n'], x['p']) in failcells and .6 <= x['accuracy'] < .86], key=lambda x: (x['n'], x['p'], x['run']))
assert all(x['steps'] < MAXS for x in low_in_fc), low_in_fc
part = sorted([x for x in F if (x['n'], x['p']) not in failcells and .6 <= x['accuracy'] < .9], key=lambda x: (x['n'], x['p'], x['run']))
assert all(x['steps'] < MAXS for x in part), part
def partT(x):
    o = [y['accuracy'] for y in cell(F, x['n'], x['p']) if y is not x]
    return f"{stopped(x)} (its other {W(len(o))} runs {g2(min(o))}-{g2(max(o))})"
runidx = collections.Counter(x['run'] for x in n10fail); byk = collections.defaultdict(list)
for i, c in sorted(runidx.items()): byk[c].append(i)
idxp = []
for c in sorted(byk, reverse=True):
    xs = byk[c]
    idxp.append(f"{runs_of(xs)} {'failed ' if not idxp else ''}in {W(c)}" + (' each' if c == 1 and len(xs) > 1 else '') + (' of the five n = 10 cells' if not idxp else ''))
idxsent = ', '.join(idxp) + f" and the other {W(K - len(runidx))} run indices in none"
top = max(runidx.values()); pf = len(n10fail) / len(n10)
P = sum(math.comb(5, j) * pf ** j * (1 - pf) ** (5 - j) for j in range(top, 6)); one = round(1 / P, -1); overall = round(1 / (1 - (1 - P) ** K))
f84 = cell(F, 8, 4); nf84 = [x for x in f84 if x['accuracy'] < .9]; s84c = cell(S, 8, 4)
l8 = [x for x in s84c if x['accuracy'] >= .84]; u8 = [x for x in s84c if x['accuracy'] < .84]
l8m = [x for x in l8 if x['steps'] == MAXS]; l8p = [x for x in l8 if x['steps'] < MAXS]   # learned at the limit / stopped by the patience
assert l8m and len(nf84) == 1
def stepr(xs): a, b = min(x['steps'] for x in xs), max(x['steps'] for x in xs); return f"{a}" if a == b else f"{a}-{b}"
l8A = ('all at the 3000-step limit' if not l8p else f"{W(len(l8m))} at the 3000-step limit and {W(len(l8p))} that the patience stopped at {stepr(l8p)} steps")
b8 = f"best at {min(x['best_step'] for x in l8m)}-{max(x['best_step'] for x in l8m)} steps"   # l8m is all of l8 while l8p is empty
l8B = (f"the {W(len(l8))} runs that learned all at the limit, {b8}" if not l8p else
       f"its {W(len(l8m))} runs that learned at the limit, {b8}; the patience stopped {andlist([stopped(x) for x in l8p])}")
h = [x for x in cell(S, 10, 4) if x['accuracy'] >= .8]; assert {x['steps'] for x in h} == {MAXS}
g24, g84, g104 = G[(2, 4)], G[(8, 4)], G[(10, 4)]
FF = (f"**Where fit fails.** {W(len(fail)).capitalize()} of fit's {N} runs stopped after {min(x['steps'] for x in fail)}-{max(x['steps'] for x in fail)} steps at chance: "
      "the plateau outlasting the patience, which also pulls Figure 1's fit means below 1 at n >= 8. "
      f"The {15 * (K - SINCE)} runs of passes {SINCE}-{last} added {W(len(since_fail))}" + (f": {failgroup(since_fail)}" if since_fail else '') + ". "
      f"{W(len(n10fail)).capitalize()} are at n = 10, {len(n10fail)} of its {len(n10)} runs: {percell}. "
      f"The other {W(len(other))} {'is' if len(other) == 1 else 'are'} {andlist([runref(x) for x in other])}, {len(other)} of the {N - len(n10)} runs at n <= 8. "
      "Every other run of those cells learned (0.86-1.00)"
      + (f" but {W(len(low_in_fc))} that the patience stopped part way: {andlist([stopped(x) for x in low_in_fc])}" if low_in_fc else '') + ". "
      + (f"In the other cells {W(len(part))} {'run was' if len(part) == 1 else 'runs were'} stopped by the patience part way, below 0.9: {andlist([partT(x) for x in part])}. " if part else '')
      + f"{idxsent[0].upper() + idxsent[1:]}. "
      "Each run draws its game, data and networks from a seed mixed from the cell and the run index, so run 8 of one cell shares nothing with run 8 of another: "
      f"at {len(n10fail)} failures in {len(n10)}, {W(top)} or more in one pass of five cells is about a 1-in-{one:.0f} draw, about 1 in {overall} over {W(K)} passes. "
      f"So each cell's mean at n = 10 is set by how many of its runs escaped, and at {W(K)} runs per cell that count says little about any one cell; only the count over the grid does. "
      f"In the column p = 4 fit is ahead at n = 8 by {g2(g84[0])}, {'beyond' if g84[0] > g84[2] else 'within'} scratch's deviation of {g2(g84[2])} "
      f"({r(g84[1], 1)} standard errors: fit has one run that stopped near chance, at {g2(nf84[0]['accuracy'])} after {nf84[0]['steps']} steps, and {W(K - 1)} that learned; "
      f"scratch has {W(len(l8))} that learned, {l8A}, and {W(len(u8))} at {g2(min(x['accuracy'] for x in u8))}-{g2(max(x['accuracy'] for x in u8))} after {min(x['steps'] for x in u8)}-{max(x['steps'] for x in u8)} steps), "
      f"and at n = 10 by {g2(g104[0])} ({r(g104[1], 1)} standard errors), where {W(len(h))} of scratch's {W(K)} runs reached {g2(min(x['accuracy'] for x in h))}-{g2(max(x['accuracy'] for x in h))} at the step limit. "
      f"At n = 2 the gap is {g2(g24[0])} ({r(g24[1], 1)} standard errors), scratch's {W(len(n2miss))} failures.")
res = set_block(res, '**Where fit fails.**', FF, True)
lim = [x for x in n10 if x['steps'] >= MAXS]; lastb = [x for x in lim if x['steps'] - x['best_step'] <= 100]
T = (f"**The 3000-step limit binds at n = 10.** {len(lim)} of fit's {len(n10)} runs at n = 10 ran to the limit, {len(lastb)} of them with their best evaluation in their last 100 steps "
     f"({g2(min(x['accuracy'] for x in lastb))}-{g2(max(x['accuracy'] for x in lastb))}): still rising when stopped. "
     "So fit's accuracy at n = 10 where it learned is what 3000 steps reach, not where it converges; "
     f"the same holds for scratch at n = 8, p = 4 ({l8B}) "
     f"and at n = 10, p = 4 (its {W(len(h))} at {g2(min(x['accuracy'] for x in h))}-{g2(max(x['accuracy'] for x in h))}, best at {min(x['best_step'] for x in h)}-{max(x['best_step'] for x in h)}). "
     "The limit is ours (`grid.max_steps`; the paper states only the patience); it keeps a run under about 25 minutes here.")
res = set_block(res, '**The 3000-step limit binds at n = 10.**', T, True)
NR = (f"**Not run at size.** 100 runs per cell: the {left} runs left are about {hrs(lo_c, left)}-{hrs(hi_c, left)} more hours of two cores at the {lo_c}-{hi_c} core-seconds per run that full passes have cost here. "
      f"That cost has varied by a factor of {r(hi_c / lo_c, 1)} between full passes over the same cells on the same kind of VM"
      + (f". Part of it is the early stops: {TENTH}, and {DEAR}. Part is the seconds per training step, which varied" if dear else '')
      + " (on 2026-12-24 the full passes in which no fit run stopped early at chance cost a sixth to over a quarter less per run "
      "in the ten hours after run 7's, which had none: 306-356 core-seconds against about 425 with its n = 2 run, from the session before, added; "
      f"run 21's pass took 1.29 times pass 20's seconds per training step; and run 29's, after a restart of the VM, about {r(STEPMS[29] / STEPMS[28], 1)} times run 28's), for reasons we did not measure, perhaps load on the shared host. "
      "Every pass's wall time, core-seconds, speed and early stops, and the hours each would give for the whole grid, are in [performance.md](performance.md) "
      "(the `figure7-game` rows and the estimate after them). The committed folder resumes it.")
res = set_block(res, '**Not run at size.**', NR, True)

# performance.md: the estimate
EST = ("The game learner's cost per step grows with n (n MLP pairs) and is arithmetic-bound: at n = 8, 64 hidden, 1000 episodes, one step (forward and backward of both modules) "
       "plus an evaluation every 10 steps takes about 10 ms on one core (estimated from the runs' times); a run stops after 300 to 3000 steps. "
       "Figure 1's full grid averaged 37 s per run (both methods) on one core, 28 core-seconds on the AVX-512 VM of 2026-12-20, so at the paper's 100 runs per cell (1500 runs) "
       "it is about 12-15.5 hours on one core, 6-8 on two (the 2.5 hours estimated here before was six times too low); its folder is committed (`docs/data/figure1-game/`) "
       "and holds all 1500 runs, 6.8 hours of two cores over four sessions. "
       "Figure 7 (10000 episodes) costs about ten times as much per step: one run per cell took about 10400 core-seconds (the three 2026-12-20 rows above), "
       "so its 100 runs per cell would take about 290 hours of one core, 145 of two (part of it ran beside builds and a CI run). "
       "The committed grid's rows above give each stint's cost: 499 core-seconds per run over its first 55 runs (an AMD EPYC without AVX-512), 528-539 per full pass on the Xeon of 2026-12-23, "
       f"and {min(PASSES)}-{max(PASSES)} over the {W(len(PASSES))} full passes on AMD EPYCs with AVX-512 from 2026-12-24 (median {r(st.median(PASSES), 0)}). "
       f"The two cheapest, {CHEAP[0]} and {CHEAP[1]}, were passes in which four and two of fit's runs at n = 10 stopped early at chance ({TENTH}), and the estimate leaves them out: "
       f"at {lo_c}-{hi_c} core-seconds per run the whole grid is about {GRIDH} hours of two cores, and the {left} runs left about {hrs(lo_c, left)}-{hrs(hi_c, left)} more. "
       "The same cells' cost has varied by up to a factor of two between passes on one VM, within hours (a median 1.22-1.70 times pass 18's seconds per training step in the five passes compared with it, 21-25), "
       f"and by {r(hi_c / lo_c, 1)} between full passes on VMs of the same kind (pass 29, after a restart of the VM, took a median {STEPMS[29]} ms per training step, pass 28 {STEPMS[28]}, pass 30, on the restarted VM a few hours later, {STEPMS[30]}, and pass 31, on the same VM in the next session, {STEPMS[31]}), "
       f"for reasons not measured{' beyond the early stops: ' + DEAR if dear else ''}. Its folder is committed too (`docs/data/figure7-game/`), with {W(K)} runs per cell so far.")
perf = set_block(perf, "The game learner's cost per step grows with n", EST, False)
rd = sub_re(open(ROOT + '/README.md').read(), r'has [a-z-]+ runs\nper cell so far', f'has {W(K)} runs\nper cell so far')
dr = open(ROOT + '/docs/data/README.md').read()
dr = sub_re(dr, r'It has \d+ runs \([a-z-]+ per cell,', f'It has {N} runs ({W(K)} per cell,')
dr = sub_re(dr, r"Figure 1's: about \d+-\d+ hours of(\s+)two cores in all", f"Figure 1's: about {GRIDH} hours of\\1two cores in all")
changed = 0
for path, text in [('docs/results.md', res), ('docs/performance.md', perf), ('README.md', rd), ('docs/data/README.md', dr)]:
    old = open(ROOT + '/' + path).read()
    if old == text: continue
    changed += 1
    if args.check:
        sys.stdout.writelines(difflib.unified_diff(old.splitlines(True), text.splitlines(True), 'a/' + path, 'b/' + path))
    else:
        dst = os.path.join(args.out, path.replace('/', '_')) if args.out else ROOT + '/' + path
        open(dst, 'w').write(text); print('wrote', dst)
if args.check and changed: sys.exit(f'{changed} file(s) differ from what runs.csv gives')
print('unchanged' if not changed else f'{changed} file(s) changed')
