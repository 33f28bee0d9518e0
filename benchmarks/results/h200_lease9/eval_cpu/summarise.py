import json, numpy as np
groups = {'b1': 'beta 1', 'lits': 'literal', 'pcs': 'priv critic'}
steps = {}
for c in ('c1','c2','c3'):
    for g in groups:
        for s in range(3):
            r=f'{g}{s}' if g!='b1' else f'b1s{s}'
for g, label in groups.items():
    for c in ('c1','c2','c3'):
        te=[];va=[];es=[]
        for s in range(3):
            r = f'{g}{s}' if g != 'b1' else f'b1s{s}'
            te.append(json.load(open(f'ev/{c}_{r}_test.json'))['successes'])
            va.append(json.load(open(f'ev/{c}_{r}_val.json'))['successes'])
            es.append(json.load(open(f'{c}/{r}/summary.json'))['env_steps'])
        print(f'{label:12s} {c} {np.mean(es)/1e6:5.1f}M test {te} {np.mean(te):.1f}  val {va} {np.mean(va):.1f}')
# GPU final eval vs CPU eval of same checkpoint
d=[]
for g in groups:
    for s in range(3):
        r = f'{g}{s}' if g != 'b1' else f'b1s{s}'
        for c in ('c1','c2','c3'):
            gpu=json.load(open(f'{c}/{r}/summary.json'))['test']['policy']['successes']
            cpu=json.load(open(f'ev/{c}_{r}_test.json'))['successes']
            d.append((r,c,gpu,cpu))
print('gpu-cpu diffs', [x[2]-x[3] for x in d], 'mean abs', np.mean([abs(x[2]-x[3]) for x in d]), 'mean', np.mean([x[2]-x[3] for x in d]))
from math import comb
op=json.load(open('ev/op_test.json')); opv=json.load(open('ev/op_val.json'))
print('OP test', op['successes'], 'val', opv['successes'])
def sign(a,b):
    n=a+b; k=min(a,b)
    return min(1.0, 2*sum(comb(n,i) for i in range(k+1))/2**n) if n else 1.0
for g, label in groups.items():
    a=b=0; bests=[]; sel=[]
    for s in range(3):
        r = f'{g}{s}' if g != 'b1' else f'b1s{s}'
        po=json.load(open(f'ev/c3_{r}_test.json'))['outcomes']
        for x,y in zip(po, op['outcomes']):
            a += (x=='success' and y!='success'); b += (y=='success' and x!='success')
        bj=json.load(open(f'ev/best_{r}_test.json')); bests.append(bj['successes'])
        sel.append(json.load(open(f'c3/{r}/summary.json'))['best']['iteration'])
    print(label, 'c3 vs OP paired: only policy', a, 'only OP', b, 'p=%.3f'%sign(a,b), '| val-best test', bests, np.mean(bests), 'best its', sel)
