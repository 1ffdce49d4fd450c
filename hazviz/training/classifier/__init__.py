"""``python -m hazviz.training.classifier``: train the second-stage crop classifier (:mod:`hazviz.detect.classify`).

Everything it learns from is a canonical, fronto-parallel view, as for the detector:

* **signs**: the generator's canonical 320² crops (``hazviz synth --protocol canonical``, YOLO
  layout) and composites of printed placards pasted upright onto real photographs and the
  generator's textures. Each sign gives crops around its true box, jittered as the detector's
  boxes are (centre ±12 %, size ±15 %, height 0-10 % short, a few degrees of roll), and the boxes
  the shipped detector itself draws on those images, labelled with the true class whatever class
  the detector gave;
* **background**: the photographs that scikit-image ships (``skimage.data``), the generator's
  surface textures and out-of-focus rooms, and the off-sign parts of the sign images: random
  boxes, and above all the boxes the shipped detector draws where there is no sign (its false
  positives on real clutter).

The two skull placards are drawn three times as often as the other classes, and every composite
has a twin with the two swapped (:func:`.sources.paste_placards`): a crop and its twin differ only
by the class digit, which is what teaches it (without twins the digit was not learnt in the budget).
Each crop is degraded as a camera does (:func:`hazviz.synth.photometric.random_degradation`,
contrast, a one-axis smear like the warp of a grazing view), ramped in after clean crops first;
no flips, no perspective. Training is budgeted in CPU time
(one torch thread), the model is exported to ONNX with the class names, crop size and margin in
its metadata, checked against torch in onnxruntime, and validated through
:class:`hazviz.detect.classify.CropClassifier` on held-out crops: the canonical validation split
and photographs that are never trained on (:data:`hazviz.synth.photos.HELD_OUT_PHOTOS`).

The package by concern: :mod:`.labels` (what it tells apart and how it crops), :mod:`.sources`
(photographs, textures, composites), :mod:`.samples` (the crop samples), :mod:`.batches`
(jitter, degradation, draws), :mod:`.model` (network, export, validation), :mod:`.train`,
:mod:`.measure` and :mod:`.cli`.

``measure`` scores detection with and without the classifier on benchmark folders (per-class
AP50 with faster-coco-eval, and the score rules of :data:`.measure.RULES`), ``sign-free`` counts
detections on sign-free frames and ``cost`` times it; none of them trains on anything.
"""
