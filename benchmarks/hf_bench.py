"""Benchmark of the transformers scorers (refexp_explain.hf) at the size of BLIP-base.

Builds a randomly initialised BlipForConditionalGeneration with BLIP-base's architecture (ViT-B/16 at
384 px, 12 layers of width 768, and its BERT-base text decoder with cross-attention, vocabulary 30,524):
the compute is the same as with the real weights. It is saved with save_pretrained to a temporary folder
and loaded back as a user's folder is. For one photo and N expressions it times `cams(image, expressions)`
batched (all N in one forward and backward: the image's layers before the explained one run once) against
one expression at a time (batch_size=1), and reports seconds per expression and the peak memory.

    python benchmarks/hf_bench.py                       # CPU (or CUDA with --device cuda), 10 expressions
    python benchmarks/hf_bench.py --kind hf-itm --expressions 10 --repeats 3
    python benchmarks/hf_bench.py --layer vision_model.encoder.layers.-1.layer_norm1   # Grad-CAM at the ViT instead
"""
import argparse, os, resource, statistics, tempfile, time
from pathlib import Path

import numpy as np
import torch

os.environ.setdefault('HF_HUB_OFFLINE', '1')
import transformers as tf
from refexp_explain.data import bundled_dataset_path, load_dataset, load_image
from refexp_explain.hf import HF_SCORERS, TINY_WORDS

def blip_base(kind:str, folder:Path)->Path:
    "A random BLIP-base-sized model of `kind` ('hf-caption' or 'hf-itm') with a processor and a BERT-size vocabulary, saved."
    specials = ['[PAD]', '[UNK]', '[CLS]', '[SEP]', '[MASK]']
    words = specials + TINY_WORDS
    words += [f'[unused{i}]' for i in range(30522 - len(words))] + ['[DEC]', '[ENC]']  # BLIP's 30,524 tokens
    (folder / 'vocab.txt').write_text('\n'.join(words) + '\n')
    cfg = tf.BlipConfig(vision_config=dict(image_size=384, patch_size=16),  # the defaults are BLIP-base's: 12 × 768, 12 heads
                        text_config=dict(vocab_size=30524, bos_token_id=30522, pad_token_id=0, sep_token_id=3, eos_token_id=3))
    torch.manual_seed(0)
    model = (tf.BlipForConditionalGeneration if kind == 'hf-caption' else tf.BlipForImageTextRetrieval)(cfg).eval()
    model.save_pretrained(folder)
    tf.BlipImageProcessorPil(size={'height': 384, 'width': 384}).save_pretrained(folder)
    tf.BertTokenizerFast(vocab=str(folder / 'vocab.txt')).save_pretrained(folder)
    return folder

def peak_rss_mb()->float: return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

def alternating(fns:dict, repeats:int)->dict:
    "Median wall seconds of each function over `repeats` rounds, the functions alternating within a round (after one warm-up call each), so that a machine's drift in load falls on all of them alike."
    for f in fns.values(): f()
    ts = {k: [] for k in fns}
    for _ in range(repeats):
        for k, f in fns.items():
            t0 = time.perf_counter(); f(); ts[k].append(time.perf_counter() - t0)
    return {k: statistics.median(v) for k, v in ts.items()}

def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--kind', default='hf-caption', choices=['hf-caption', 'hf-itm'])
    ap.add_argument('--expressions', type=int, default=10, help='expressions of the one photo (default 10)')
    ap.add_argument('--repeats', type=int, default=2)
    ap.add_argument('--device', default='cpu')
    ap.add_argument('--layer', default=None, help='the explained layer (default: the family default)')
    ap.add_argument('--threads', type=int, default=0, help='torch threads (0: unchanged)')
    a = ap.parse_args()
    if a.threads: torch.set_num_threads(a.threads)
    tf.utils.logging.disable_progress_bar(); tf.utils.logging.set_verbosity_error()
    ds = load_dataset(bundled_dataset_path())
    img = load_image(next(iter(ds)).image.path)
    phrases = [s.expression for s in ds][:a.expressions]
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        folder = blip_base(a.kind, Path(d))
        build = time.perf_counter() - t0
        t0 = time.perf_counter()
        s = HF_SCORERS[a.kind](str(folder), layer=a.layer, device=a.device, batch_size=max(1, a.expressions))
        load = time.perf_counter() - t0
        n = sum(p.numel() for p in s.model.parameters())
        print(f"{a.kind}: BLIP-base-sized random model, {n / 1e6:.0f} M parameters, explained layer {s.layer}, grid {s.grid}; "
              f"device {s.device}, {torch.get_num_threads()} torch threads; built and saved in {build:.1f} s, loaded (digest included) in {load:.1f} s")
        print(f"photo {img.shape[1]}×{img.shape[0]}, {len(phrases)} expressions, median of {a.repeats} rounds (batched and one at a time alternating) after a warm-up")
        if s.device.type == 'cuda': torch.cuda.reset_peak_memory_stats()
        rss0 = peak_rss_mb()
        def run(batch):
            s.batch_size = batch
            return s.cams(img, phrases)
        t = alternating({'batched': lambda: run(len(phrases)), 'single': lambda: run(1)}, a.repeats)
        batched, single = t['batched'], t['single']
        rss_b = peak_rss_mb()
        gpu_b = torch.cuda.max_memory_allocated() / 2**20 if s.device.type == 'cuda' else None
        k = len(phrases)
        print(f"{'':<28}{'s / expression':>16}{'s / photo':>12}")
        print(f"{'batched (one pass)':<28}{batched / k:>16.3f}{batched:>12.2f}")
        print(f"{'one at a time':<28}{single / k:>16.3f}{single:>12.2f}")
        print(f"batched is {single / batched:.1f}× cheaper per expression (goal ≥ 3× at 10 expressions)")
        print(f"peak RSS of this process: {rss0:.0f} MB after loading, {rss_b:.0f} MB after the runs"
              + (f"; peak CUDA memory {gpu_b:.0f} MB" if gpu_b is not None else ''))

if __name__ == '__main__': main()
