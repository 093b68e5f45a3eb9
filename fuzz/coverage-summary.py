#!/usr/bin/env python3
import re,sys,collections
# Summarise libFuzzer -print_coverage output: per sapo-core source file, functions covered / listed and edges.
pat=re.compile(r'^(COVERED|UNCOVERED)_FUNC: hits: (\d+) edges: (\d+)/(\d+) (.*) (\S+):(\d+)$')
per=collections.defaultdict(lambda:[0,0,0,0])
for line in open(sys.argv[1], errors='replace'):
    m=pat.match(line.strip())
    if not m: continue
    kind,hits,e,t,fn,path,ln=m.groups()
    if '/shared/src/' not in path: continue
    f=path.split('/shared/src/')[1]
    p=per[f]; p[1]+=1; p[3]+=int(t); p[2]+=int(e)
    if kind=='COVERED': p[0]+=1
for f,(c,n,e,t) in sorted(per.items()):
    print(f"  {f}: functions {c}/{n}, edges {e}/{t}")
