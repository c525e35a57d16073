import re,sys,glob
# Functions longer than N lines (default 80) in crates/*/src, outside #[cfg(test)] modules.
# A function says why it is one piece with "(Over 80 lines: ...)" in its doc comment.
# From the repository root: `python3 scripts/long_functions.py [N]` (see CONTRIBUTING.md).
N=int(sys.argv[1]) if len(sys.argv)>1 else 80
STR=re.compile(r'r#"[^"]*(?:"(?!#)[^"]*)*"#|"(?:\\.|[^"\\])*"|\'(?:\\.|[^\'\\])\'',re.S)
out=[]
for f in glob.glob('crates/*/src/**/*.rs',recursive=True):
    raw=open(f).read()
    # blank string and char literals, keeping their newlines
    raw=STR.sub(lambda m: re.sub(r'[^\n]',' ',m.group(0)),raw)
    L=raw.split('\n')
    stop=next((i for i,l in enumerate(L) if l.startswith('#[cfg(test)]') and i+1<len(L) and 'mod ' in L[i+1]),len(L))
    i=0
    while i<stop:
        m=re.match(r'\s*(pub(\([a-z]+\))?\s+)?(const\s+)?fn\s+(\w+)',L[i])
        if m:
            depth=0;started=False;j=i
            while j<len(L):
                line=L[j].split('//')[0]
                depth+=line.count('{')-line.count('}')
                if '{' in line: started=True
                if started and depth<=0: break
                if not started and line.rstrip().endswith(';'): break
                j+=1
            n=j-i+1
            # the doc comment above (attributes aside) may say why it is one piece
            k=i-1
            while k>=0 and L[k].strip().startswith('#['): k-=1
            doc=[]
            while k>=0 and L[k].strip().startswith('///'): doc.append(L[k]); k-=1
            reason=re.search(r'(?i)over ~?80 lines',' '.join(' '.join(doc).replace('///','').split())) is not None
            if n>N: out.append((n,f,m.group(4),i+1,reason))
            i=j+1 if started else i+1
        else: i+=1
for n,f,name,l,reason in sorted(out,reverse=True):
    print(n,f+':'+str(l),name,'(reason given)' if reason else '')
print(len(out),'functions over',N,'of which',sum(1 for o in out if not o[4]),'without a reason ("Over 80 lines: ..." in the doc comment)')
