"""The figures recorded by hand in a past commit's notebook, extracted into JSON as a historical record.

Section 7 of nbs/01_gradcam.ipynb ("What was tried, and what it measured") held two hand-typed markdown tables of
stage-1 variants (pointing game by difficulty; and hit@1 / hit@3 / top-1 IoU >= 0.5 / pointing of the segment-pooling
variants). The section moved to nbs/experiments/heatmap_variants.ipynb, which prints re-measured figures from the
benchmarks' JSON files; the rows that could not be re-measured (older readers, other backbones, ideas whose code was
not kept) are printed from this file instead, labelled with the commit they were recorded in. The cells and the notes
under the table are copied verbatim (strings, not parsed numbers), so nothing is re-typed.

    python benchmarks/recorded_figures.py [--commit pre21] [--json benchmarks/results/recorded_pre21_gradcam_s7.json]
"""
import argparse, json, re, subprocess

def md_tables(text):
    "The markdown tables of `text`: a list of {'header': [...], 'rows': [[...], ...]} (cells stripped, verbatim)."
    tables, cur = [], None
    for line in text.splitlines():
        t = line.strip()
        if t.startswith('|') and t.endswith('|'):
            cells = [c.strip() for c in t[1:-1].split('|')]
            if cur is None: cur = {'header': cells, 'rows': []}
            elif not all(set(c) <= set('-: ') for c in cells): cur['rows'].append(cells)
        elif cur is not None: tables.append(cur); cur = None
    if cur is not None: tables.append(cur)
    return tables

def md_bullets(text, after='Reading the table:'):
    "The top-level bullets of `text` after the line `after`: a list of {'title': its bold lead (or first words), 'text': verbatim}."
    body = text.split(after, 1)[1].split('\n\nSpeed:', 1)[0]
    out = []
    for b in re.split(r'\n- ', '\n' + body.strip())[1:]:
        m = re.match(r'\*\*(.+?)\*\*', b)
        out.append({'title': (m.group(1) if m else ' '.join(b.split()[:8])).rstrip('.'), 'text': b.strip()})
    return out

def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--commit', default='pre21', help='the commit (or tag) whose notebook holds the figures')
    ap.add_argument('--notebook', default='nbs/01_gradcam.ipynb')
    ap.add_argument('--section', default='## 7. What was tried, and what it measured')
    ap.add_argument('--json', default='benchmarks/results/recorded_pre21_gradcam_s7.json')
    a = ap.parse_args(argv)
    sha = subprocess.run(['git', 'rev-parse', a.commit + '^{commit}'], capture_output=True, text=True, check=True).stdout.strip()
    nb = json.loads(subprocess.run(['git', 'show', f'{sha}:{a.notebook}'], capture_output=True, text=True, check=True).stdout)
    cell = next(''.join(c['source']) for c in nb['cells'] if ''.join(c['source']).startswith(a.section))
    out = {'what': f'figures typed by hand in {a.notebook} at commit {a.commit} ({sha}), section "{a.section[3:]}"; '
                   'a historical record, copied verbatim, not re-measured',
           'commit': sha, 'ref': a.commit, 'notebook': a.notebook, 'intro': cell.split('\n\n')[1],
           'tables': md_tables(cell), 'bullets': md_bullets(cell)}
    open(a.json, 'w').write(json.dumps(out, indent=1, ensure_ascii=False) + '\n')
    print(f"{a.json}: {len(out['tables'])} tables, {[len(t['rows']) for t in out['tables']]} rows, {len(out['bullets'])} notes, from {sha[:10]}")

if __name__ == '__main__': main()
