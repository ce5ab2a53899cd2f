"""The committed shared test vectors equal a fresh regeneration, and their
written descriptions are complete enough to reimplement them (an independent
WBF written from the description reproduces ensemble_boxes' answers)."""

import json

import numpy as np
import pytest

from ecofusion_models import testvectors

FILES = sorted(testvectors.BUILDERS)


@pytest.mark.parametrize("fname", FILES)
def test_committed_equals_regenerated(fname):
    path = testvectors.DEFAULT_DIR / fname
    assert path.exists(), f"{path} missing: run python -m ecofusion_models.testvectors"
    fresh = testvectors.render(testvectors.BUILDERS[fname]())
    assert path.read_text() == fresh, f"{fname} is stale: run python -m ecofusion_models.testvectors"


@pytest.mark.parametrize("fname", FILES)
def test_small_and_valid(fname):
    path = testvectors.DEFAULT_DIR / fname
    assert path.stat().st_size < 200_000
    doc = json.loads(path.read_text())
    assert doc["description"] and doc["cases"]
    names = [c["name"] for c in doc["cases"]]
    assert len(names) == len(set(names))


def test_generate_writes_all(tmp_path):
    paths = testvectors.generate(tmp_path)
    assert sorted(p.name for p in paths) == FILES


def _iou(a, b):
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def _wbf_from_description(branches, weights, p):
    """WBF as wbf.json's description states it, in plain Python (float32 where it says so)."""
    w, h = p["image_size"]
    weights = weights or [1.0] * len(branches)
    per_label = {}
    for t, br in enumerate(branches):
        for box, s, lab in zip(br["boxes"], br["scores"], br["labels"]):
            if s < p["skip_box_thr"]:
                continue
            x1, y1, x2, y2 = box[0] / w, box[1] / h, box[2] / w, box[3] / h
            x1, x2 = min(x1, x2), max(x1, x2)
            y1, y2 = min(y1, y2), max(y1, y2)
            x1, y1, x2, y2 = (min(max(v, 0.0), 1.0) for v in (x1, y1, x2, y2))
            if (x2 - x1) * (y2 - y1) == 0.0:
                continue
            per_label.setdefault(lab, []).append((s * weights[t], [x1, y1, x2, y2]))
    out = []
    for lab, boxes in per_label.items():
        boxes.sort(key=lambda b: -b[0])
        clusters = []  # [members, fused box, fused score]
        for s, b in boxes:
            best, best_iou = -1, p["iou_thr"]
            for k, c in enumerate(clusters):
                v = _iou(c[1], b)
                if v > best_iou:
                    best, best_iou = k, v
            if best < 0:
                clusters.append([[(s, b)], b, s])
            else:
                c = clusters[best]
                c[0].append((s, b))
                conf = np.float32(0)
                acc = np.zeros(4, dtype=np.float32)
                for ms, mb in c[0]:
                    acc += np.float32(ms) * np.array(mb, dtype=np.float32)
                    conf += ms
                c[1] = (acc / np.float32(conf)).astype(np.float64).tolist()
                c[2] = float(np.float32(conf / len(c[0])))
        for members, fb, fs in clusters:
            out.append((fs * min(len(weights), len(members)) / sum(weights), fb, lab))
    out.sort(key=lambda o: -o[0])
    return out


def test_wbf_description_reimplementation_matches():
    doc = json.loads((testvectors.DEFAULT_DIR / "wbf.json").read_text())
    tol = doc["tolerance"]
    for case in doc["cases"]:
        got = _wbf_from_description(case["branches"], case["weights"], doc["parameters"])
        e = case["expected"]
        assert len(got) == len(e["scores"]), case["name"]
        for (s, b, lab), es, eb, el in zip(got, e["scores"], e["boxes_normalised"], e["labels"]):
            assert lab == el, case["name"]
            assert abs(s - es) <= tol["scores"], case["name"]
            assert np.max(np.abs(np.array(b) - eb)) <= tol["boxes_normalised"], case["name"]
