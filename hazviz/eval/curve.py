"""AP50 from a match that is already made: COCO's accumulation at IoU 0.5 over any subset of images,
so that the error breakdown can re-score a curve with some error kinds fixed without running COCO again.
"""

from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

REC_THRS = np.linspace(0.0, 1.0, 101)  # COCO's recall points
MAX_DETS = 100  # COCO's detections per image and category (its largest maxDets)


class Curve:
    """The detections of a curve as COCO accumulates them at IoU 0.5, for AP50 over any images.

    COCO's AP50 from the match that is already known, computed as faster-coco-eval computes it:
    per image and category the best ``MAX_DETS`` boxes, all ranked by score (ties by image id, then
    by the order of the results), precision made monotone, read at the 101 recall points, averaged
    over the categories with signs. It agrees with :meth:`hazviz.eval.coco.CocoEvaluator.ap50` on the results
    :meth:`JudgedResults.fixed` writes (a test holds them equal), at a fraction of the cost: the
    error breakdown evaluates every subset of error kinds fixed in every metadata group.

    Args:
        images, categories, scores, tps, order: (D,) each detection's image id, category id, score,
            whether it found a sign, and its index in the results.
        signs: ``(image id, category id)`` of every sign.
        categories: the ground truth's category ids.
    """

    def __init__(self, images: np.ndarray, categories: np.ndarray, scores: np.ndarray, tps: np.ndarray,
                 order: np.ndarray, signs: Sequence[tuple[int, int]], all_categories: Sequence[int]):
        # the best MAX_DETS per image and category, in the image's score order
        within = np.lexsort((order, -scores, categories, images))
        key = np.stack([images[within], categories[within]], 1)
        first = np.r_[True, (key[1:] != key[:-1]).any(1)] if len(key) else np.zeros(0, bool)
        start = np.maximum.accumulate(np.where(first, np.arange(len(key)), 0)) if len(key) else first
        kept = within[np.arange(len(key)) - start < MAX_DETS]
        rank = kept[np.lexsort((order[kept], images[kept], -scores[kept]))]
        self.images, self.categories, self.tps = images[rank], categories[rank], tps[rank].astype(bool)
        self.sign_images = np.array([s[0] for s in signs], np.int64)
        self.sign_categories = np.array([s[1] for s in signs], np.int64)
        self.all_categories = list(all_categories)

    def ap50(self, image_ids: Iterable[int] | None = None) -> float | None:
        """AP50 over ``image_ids`` (all images when None); None where they hold no sign."""
        on = np.ones(len(self.images), bool) if image_ids is None else np.isin(self.images, list(image_ids))
        signs_on = (np.ones(len(self.sign_images), bool) if image_ids is None
                    else np.isin(self.sign_images, list(image_ids)))
        aps = []
        for c in self.all_categories:
            npos = int((self.sign_categories[signs_on] == c).sum())
            if npos == 0:
                continue
            tp = self.tps[on & (self.categories == c)]
            if not len(tp):
                aps.append(0.0)
                continue
            tp_sum, fp_sum = np.cumsum(tp), np.cumsum(~tp)
            recall = tp_sum / npos
            precision = np.maximum.accumulate((tp_sum / (fp_sum + tp_sum + np.spacing(1)))[::-1])[::-1]
            at = np.searchsorted(recall, REC_THRS, side="left")
            aps.append(float(np.where(at < len(precision), precision[np.minimum(at, len(precision) - 1)], 0.0).mean()))
        return round(float(np.mean(aps)), 6) if aps else None
