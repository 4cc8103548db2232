"""The grounded backend (Grounding DINO boxes + SAM masks) on tiny random ONNX models with the
documented signatures, built here: prompt -> caption tokens -> boxes -> masks -> class image."""

from __future__ import annotations

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from osiris_ros.perception.onnx_model import OnnxModel
from osiris_ros.perception.segmentation import SegmentationConfig, SegmentationInput, make_segmenter
from osiris_ros.perception.segmentation.grounded import GroundedSegmenter, build_caption
from osiris_ros.perception.segmentation.text_encoder import VOCAB, WordPieceTokenizer
from osiris_ros.semantics import CLASS_BY_NAME

QUERIES, DIM = 12, 8


def _save(graph, path) -> str:
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return str(path)


def _init(rng, name, shape, scale=1.0):
    return numpy_helper.from_array((rng.standard_normal(shape) * scale).astype(np.float32), name)


def tiny_grounding_dino(path, rng) -> str:
    """img, input_ids, attention_mask, position_ids, token_type_ids, text_token_mask -> logits, boxes."""
    const = lambda name, arr: numpy_helper.from_array(np.asarray(arr), name)  # noqa: E731
    nodes = [
        helper.make_node("GlobalAveragePool", ["img"], ["pooled"]),
        helper.make_node("Flatten", ["pooled"], ["flat"]),
        helper.make_node("MatMul", ["flat", "Wq"], ["qflat"]),
        helper.make_node("Reshape", ["qflat", "q_shape"], ["q"]),
        helper.make_node("Mod", ["input_ids", "vocab_mod"], ["ids"]),
        helper.make_node("Gather", ["E", "ids"], ["tok"]),
        helper.make_node("Transpose", ["tok"], ["tokT"], perm=[0, 2, 1]),
        helper.make_node("MatMul", ["q", "tokT"], ["lg"]),
        helper.make_node("Shape", ["input_ids"], ["ids_shape"]),
        helper.make_node("Slice", ["ids_shape", "one", "two"], ["t"]),
        helper.make_node("Sub", ["max_t", "t"], ["padlen"]),
        helper.make_node("Concat", ["zeros5", "padlen"], ["pads"], axis=0),
        helper.make_node("Pad", ["lg", "pads", "neg"], ["logits"], mode="constant"),
        helper.make_node("MatMul", ["flat", "Wb"], ["bflat"]),
        helper.make_node("Add", ["bflat", "Bb"], ["bflat2"]),
        helper.make_node("Reshape", ["bflat2", "b_shape"], ["braw"]),
        helper.make_node("Sigmoid", ["braw"], ["boxes"]),
    ]
    inits = [
        _init(rng, "Wq", (3, QUERIES * DIM), 3.0),
        _init(rng, "E", (64, DIM)),
        _init(rng, "Wb", (3, QUERIES * 4)),
        _init(rng, "Bb", (QUERIES * 4,)),
        const("q_shape", np.array([1, QUERIES, DIM], np.int64)),
        const("b_shape", np.array([1, QUERIES, 4], np.int64)),
        const("vocab_mod", np.array(64, np.int64)),
        const("one", np.array([1], np.int64)),
        const("two", np.array([2], np.int64)),
        const("max_t", np.array([256], np.int64)),
        const("zeros5", np.zeros(5, np.int64)),
        const("neg", np.array(-20.0, np.float32)),
    ]
    inputs = [
        helper.make_tensor_value_info("img", TensorProto.FLOAT, [1, 3, 96, 160]),
        helper.make_tensor_value_info("input_ids", TensorProto.INT64, [1, "T"]),
        helper.make_tensor_value_info("attention_mask", TensorProto.BOOL, [1, "T"]),
        helper.make_tensor_value_info("position_ids", TensorProto.INT64, [1, "T"]),
        helper.make_tensor_value_info("token_type_ids", TensorProto.INT64, [1, "T"]),
        helper.make_tensor_value_info("text_token_mask", TensorProto.BOOL, [1, "T", "T"]),
    ]
    outputs = [
        helper.make_tensor_value_info("logits", TensorProto.FLOAT, [1, QUERIES, 256]),
        helper.make_tensor_value_info("boxes", TensorProto.FLOAT, [1, QUERIES, 4]),
    ]
    return _save(helper.make_graph(nodes, "tiny_gdino", inputs, outputs, inits), path)


def tiny_sam_encoder(path, rng) -> str:
    nodes = [
        helper.make_node("AveragePool", ["image"], ["small"], kernel_shape=[16, 16], strides=[16, 16]),
        helper.make_node("Conv", ["small", "W"], ["image_embeddings"]),
    ]
    inputs = [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, 1024, 1024])]
    outputs = [helper.make_tensor_value_info("image_embeddings", TensorProto.FLOAT, [1, 256, 64, 64])]
    return _save(
        helper.make_graph(nodes, "tiny_sam_enc", inputs, outputs, [_init(rng, "W", (256, 3, 1, 1))]), path
    )


def tiny_sam_decoder(path, rng, size_input: str = "orig_im_size") -> str:
    const = lambda name, arr: numpy_helper.from_array(np.asarray(arr), name)  # noqa: E731
    nodes = [
        helper.make_node("Conv", ["image_embeddings", "W"], ["low"]),
        helper.make_node("Cast", [size_input], ["hw"], to=TensorProto.INT64),
        helper.make_node("Concat", ["ones2", "hw"], ["sizes"], axis=0),
        helper.make_node("Resize", ["low", "", "", "sizes"], ["masks"], mode="linear"),
        helper.make_node("ReduceMean", ["low"], ["iou_predictions"], axes=[2, 3], keepdims=0),
    ]
    specs = {
        "image_embeddings": [1, 256, 64, 64],
        "point_coords": [1, "N", 2],
        "point_labels": [1, "N"],
        "mask_input": [1, 1, 256, 256],
        "has_mask_input": [1],
        size_input: [2],
    }
    inputs = [helper.make_tensor_value_info(n, TensorProto.FLOAT, s) for n, s in specs.items()]
    outputs = [
        helper.make_tensor_value_info("masks", TensorProto.FLOAT, [1, 1, "H", "W"]),
        helper.make_tensor_value_info("iou_predictions", TensorProto.FLOAT, [1, 1]),
    ]
    inits = [_init(rng, "W", (1, 256, 1, 1), 0.2), const("ones2", np.ones(2, np.int64))]
    return _save(helper.make_graph(nodes, "tiny_sam_dec", inputs, outputs, inits), path)


@pytest.fixture(scope="module")
def tiny_models(tmp_path_factory):
    d = tmp_path_factory.mktemp("grounded")
    rng = np.random.default_rng(5)
    return {
        "grounding_model": tiny_grounding_dino(d / "gdino.onnx", rng),
        "sam_encoder": tiny_sam_encoder(d / "sam_enc.onnx", rng),
        "sam_decoder": tiny_sam_decoder(d / "sam_dec.onnx", rng),
        "bad_decoder": tiny_sam_decoder(d / "sam_dec_bad.onnx", rng, size_input="image_size"),
    }


def test_caption_matches_the_reference_masks():
    tok = WordPieceTokenizer(VOCAB)
    cap = build_caption(["blueberry bush", "dirt track"], tok)
    ids = cap.input_ids[0].tolist()
    words = [tok.wordpieces(w) for w in ("blueberry", "bush", "dirt", "track")]
    dot = tok.vocab["."]
    assert ids == [tok.cls, *words[0], *words[1], dot, *words[2], *words[3], dot, tok.sep]
    n1 = len(words[0]) + len(words[1])
    n2 = len(words[2]) + len(words[3])
    # position ids restart in each phrase (its "." included); [CLS], [SEP] are 0
    assert cap.position_ids[0].tolist() == [0, *range(n1 + 1), *range(n2 + 1), 0]
    assert cap.spans == ((1, 1 + n1), (2 + n1, 2 + n1 + n2))
    m = cap.text_token_mask[0]
    expected = np.zeros_like(m)
    expected[0, 0] = expected[-1, -1] = True
    expected[1 : 2 + n1, 1 : 2 + n1] = True
    expected[2 + n1 : 3 + n1 + n2, 2 + n1 : 3 + n1 + n2] = True
    assert np.array_equal(m, expected)


def test_prompt_to_class_image_on_tiny_models(tiny_models):
    prompts = ("blueberry bush", "dirt track", "trellis post")
    config = SegmentationConfig(
        backend="grounded",
        prompts=prompts,
        produce=("blueberry bush",),
        traversable=("dirt track",),
        box_threshold=0.3,
        text_threshold=0.2,
        **{k: v for k, v in tiny_models.items() if k != "bad_decoder"},
    )
    seg, table = make_segmenter(config)
    assert isinstance(seg, GroundedSegmenter)
    wanted = {CLASS_BY_NAME[n].id for n in ("plant", "path", "post")}
    assert table.class_ids == wanted
    rng = np.random.default_rng(1)
    image = rng.integers(0, 255, (120, 200, 3), np.uint8)
    # detections agree with the documented decoding of the raw outputs
    gd = OnnxModel(tiny_models["grounding_model"], require_card=False)
    logits, boxes = gd.run(seg.gdino_feeds(image), ["logits", "boxes"])
    t = seg.caption.input_ids.shape[1]
    assert np.all(logits[0, :, t:] == -20.0)  # padding beyond the caption is ignored
    prob = 1 / (1 + np.exp(-logits[0, :, :t]))
    dets = seg.detect(image)
    kept = [q for q in range(QUERIES) if prob[q].max() >= 0.3]
    assert 0 < len(dets) <= len(kept)
    for d in dets:
        q = kept[[round(float(prob[k].max()), 6) for k in kept].index(round(d.score, 6))]
        a, b = seg.caption.spans[d.prompt]
        assert prob[q, a:b].max() == max(prob[q, s0:s1].max() for s0, s1 in seg.caption.spans)
        cx, cy, w, h = boxes[0, q]
        assert d.box[0] == pytest.approx(max((cx - w / 2) * 200, 0), abs=1e-3)
        assert d.box[3] == pytest.approx(min((cy + h / 2) * 120, 120), abs=1e-3)
    labels = seg.segment(SegmentationInput(camera=None, image=image))
    assert labels.shape == (120, 200) and labels.dtype == np.uint8
    assert set(np.unique(labels)) <= wanted | {0}
    inside_any = np.zeros(labels.shape, bool)
    for d in dets:
        x0, y0, x1, y1 = d.box
        inside_any[int(y0) : int(np.ceil(y1)), int(x0) : int(np.ceil(x1))] = True
    assert not np.any(labels[~inside_any])  # nothing outside the boxes
    # the most confident box is painted last: its mask pixels carry its prompt's class
    emb, scale = seg.embed_image(image)
    top = max(dets, key=lambda d: d.score)
    m = seg.mask(emb, scale, top.box, labels.shape)
    assert m.any()
    assert np.all(labels[m] == seg.class_of[top.prompt])


def test_wrong_signature_is_one_line(tiny_models):
    config = SegmentationConfig(
        backend="grounded",
        grounding_model=tiny_models["grounding_model"],
        sam_encoder=tiny_models["sam_encoder"],
        sam_decoder=tiny_models["bad_decoder"],
    )
    with pytest.raises(ValueError, match="orig_im_size"):
        make_segmenter(config)
    with pytest.raises(ValueError, match="sam_encoder is empty"):
        make_segmenter(SegmentationConfig(backend="grounded", grounding_model=tiny_models["grounding_model"]))
