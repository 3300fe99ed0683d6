"""Images sized for the VLM and requests within the provider's limits (select2plan.vlm.images),
through the real planners and the real SDK clients against loopback servers that refuse what
the real services refuse (a request body over the limit)."""

from __future__ import annotations

import base64
import json
import warnings

import cv2
import numpy as np
import pytest
from stubs import LoopbackServer, Reply, Request, gemini_answer, is_gemini, openai_answer

from select2plan.annotate import annotate_tpv
from select2plan.annotate.tpv import MIN_FONT_SCALE, label_height
from select2plan.eval.tpv import frame_input
from select2plan.keypoints import Keypoints
from select2plan.memory import open_retriever
from select2plan.planners import TPVInput, TPVPlanner
from select2plan.vlm import make_client
from select2plan.vlm.base import Conversation, ImagePart, Turn
from select2plan.vlm.estimate import gemini_image_tokens, image_size, patch_image_tokens
from select2plan.vlm.images import (
    GEMINI_IMAGE_BUDGET,
    OPENAI_IMAGE_BUDGET,
    EncodedImages,
    ImageBudget,
    VLMRequestTooLarge,
    encode_image,
    fit_request,
    request_bytes,
)

PLAN = json.dumps({"labels": [1], "dangerous": [], "explanation": "toward 1"})


class LimitedVLM(LoopbackServer):
    """A Gemini / OpenAI-compatible server with a request-size limit, refusing a larger body
    as the real ones do (Gemini: 400 INVALID_ARGUMENT "Request payload size exceeds the
    limit"; an OpenAI-compatible server behind a proxy: 413) and answering label 1 otherwise."""

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self.refused = 0
        super().__init__(self._reply)

    def _reply(self, request: Request) -> Reply:
        if len(request.raw) > self.limit:
            self.refused += 1
            if is_gemini(request):
                return Reply(400, {"error": {"code": 400, "status": "INVALID_ARGUMENT",
                                             "message": "Request payload size exceeds the "
                                                        f"limit: {self.limit} bytes."}})
            return Reply(413, {"error": {"message": "Request Entity Too Large"}})
        if is_gemini(request):
            return gemini_answer(PLAN, tin=100, tout=7)
        return openai_answer(PLAN, tin=100, tout=7)


def client_for(kind: str, server: LoopbackServer, **kw):
    if kind == "gemini":
        return make_client("gemini", "gemini-2.5-flash", base_url=server.url, api_key="k",
                           max_retries=0, **kw)
    return make_client("openai", "m", base_url=server.url + "/v1", max_retries=0, **kw)


def sent_images(request: Request) -> list[tuple[str, bytes]]:
    """(mime type, bytes) of every inline image of a Gemini or OpenAI-compatible request."""
    body = request.body
    out = []
    if "contents" in body:
        for c in body["contents"]:
            for p in c["parts"]:
                d = p.get("inlineData") or p.get("inline_data")
                if d:
                    data = d["data"]  # google-genai sends URL-safe base64, unpadded
                    out.append((d.get("mimeType") or d.get("mime_type"),
                                base64.urlsafe_b64decode(data + "=" * (-len(data) % 4))))
        return out
    for m in body["messages"]:
        if isinstance(m["content"], list):
            for p in m["content"]:
                if p.get("type") == "image_url":
                    head, data = p["image_url"]["url"].split(",", 1)
                    out.append((head[5:].split(";")[0], base64.b64decode(data)))
    return out


@pytest.fixture(scope="module")
def hd_set(tmp_path_factory):
    """A 1920x1080 synthetic dataset (1 room, 6 frames) and its memory (classical embedder)."""
    from select2plan.cli import main
    from select2plan.datasets.tpv import load_tpv_dataset

    root = tmp_path_factory.mktemp("hd")
    assert main(["synth", "tpv", "--out", str(root / "ds"), "--frames", "6", "--rooms", "1",
                 "--cameras", "1", "--seed", "5", "--width", "1920", "--height", "1080"]) == 0
    assert main(["memory", "build", "--from-dataset", str(root / "ds"), "--embedder",
                 "classical", "--out", str(root / "mem")]) == 0
    return load_tpv_dataset(root / "ds"), root / "mem"


# ---- the budget -------------------------------------------------------------------------------


def test_budget_sizes_follow_the_providers_rules():
    assert GEMINI_IMAGE_BUDGET.size_for(1920, 1080) == (1024, 576)
    assert gemini_image_tokens(1024, 576) == 2 * 258  # two 768-px tiles, not six
    assert OPENAI_IMAGE_BUDGET.size_for(640, 480) == (640, 480)  # never enlarged
    w, h = OPENAI_IMAGE_BUDGET.size_for(3000, 3000)  # square: the pixel bound binds
    assert w * h <= 1280 * 28 * 28 and max(w, h) <= 1024
    assert ImageBudget(max_side=None, max_pixels=None).size_for(4000, 3000) == (4000, 3000)
    for bad, field in [({"max_side": 0}, "max_side"), ({"quality": 101}, "quality"),
                       ({"format": "gif"}, "format"), ({"quality": 40, "min_quality": 50},
                                                       "min_quality"),
                       ({"max_side": 300, "min_side": 448}, "min_side")]:
        with pytest.raises(ValueError, match=field):
            ImageBudget(**bad)


@pytest.mark.parametrize("fmt,mime", [("jpeg", "image/jpeg"), ("webp", "image/webp"),
                                      ("png", "image/png")])
def test_encode_image_resizes_and_encodes(fmt, mime):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (1080, 1920, 3), dtype=np.uint8)
    part = encode_image(img, ImageBudget(max_side=800, min_side=400, format=fmt))
    assert part.mime_type == mime and image_size(part) == (800, 450)
    back = cv2.imdecode(np.frombuffer(part.data, np.uint8), cv2.IMREAD_COLOR)
    assert back.shape == (450, 800, 3)


def test_encoded_images_are_cached_per_image_and_budget():
    calls = []

    def load():
        calls.append(1)
        return np.full((100, 200, 3), 7, np.uint8)

    cache = EncodedImages(max_entries=2)
    a = cache.get("ref-a", OPENAI_IMAGE_BUDGET, load)
    assert cache.get("ref-a", OPENAI_IMAGE_BUDGET, load) is a and len(calls) == 1
    cache.get("ref-a", OPENAI_IMAGE_BUDGET.with_(quality=50), load)  # another budget: encoded
    assert len(calls) == 2 and (cache.hits, cache.misses) == (1, 2)
    cache.get("ref-b", OPENAI_IMAGE_BUDGET, load)  # bounded: the oldest entry goes
    assert len(cache) == 2


def test_keypoints_scaled_stay_inside_the_resized_image():
    kp = Keypoints(labels=np.array([1, 2], np.int32),
                   xy=np.array([[1919.4, 1079.4], [0.0, 0.0]], np.float32),
                   ring=np.array([1, 1], np.int32), angle=np.zeros(2, np.float32),
                   center=(960.0, 540.0))
    s = kp.scaled(1024 / 1920, 576 / 1080)
    assert s.xy[0, 0] < 1024 - 0.5 and s.xy[0, 1] < 576 - 0.5 and (s.xy >= -0.5).all()
    assert s.center == pytest.approx((511.77, 287.77), abs=0.01)
    assert s.labels is kp.labels


# ---- labels at the budget size ----------------------------------------------------------------


@pytest.mark.parametrize("budget", [GEMINI_IMAGE_BUDGET, OPENAI_IMAGE_BUDGET,
                                    GEMINI_IMAGE_BUDGET.with_(max_side=768)],
                         ids=["gemini", "openai", "768"])
def test_labels_are_legible_at_the_budget_size(hd_set, budget):
    """A 1080p frame is resized to the budget before it is annotated: every label is drawn at
    that size, no two label boxes touch, each is at least the annotator's minimum height."""
    ds, _ = hd_set
    planner = TPVPlanner(make_client("openai", "m", base_url="http://127.0.0.1:9/v1"),
                         image_budget=budget)
    least = label_height(MIN_FONT_SCALE)
    for rec in list(ds.records)[:4]:
        inp = frame_input(ds, rec)
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # "labels still touch" would be a failure
            ann = planner._annotate(inp, rec.keypoints, budget)
        assert ann.image.shape[1::-1] == budget.size_for(1920, 1080)
        boxes = np.array(list(ann.label_boxes.values()))
        assert len(boxes) == len(rec.keypoints) + 1
        assert ((boxes[:, 3] - boxes[:, 1]) >= least).all()
        x0, y0, x1, y1 = (boxes[:, i] for i in range(4))
        overlap = ((x0[:, None] < x1[None]) & (x0[None] < x1[:, None])
                   & (y0[:, None] < y1[None]) & (y0[None] < y1[:, None]))
        np.fill_diagonal(overlap, False)
        assert not overlap.any()
        # the label of each keypoint sits at its scaled pixel
        sx, sy = ann.image.shape[1] / 1920, ann.image.shape[0] / 1080
        for lab, (x, y) in ann.label_to_xy.items():
            ox, oy = rec.keypoints.point(lab)
            assert x == pytest.approx((ox + 0.5) * sx - 0.5, abs=0.01)
            assert y == pytest.approx((oy + 0.5) * sy - 0.5, abs=0.01)


def test_min_label_height_is_what_the_annotator_draws():
    img = np.zeros((200, 200, 3), np.uint8)
    kp = Keypoints(labels=np.array([1], np.int32), xy=np.array([[150, 150]], np.float32),
                   ring=np.array([1], np.int32), angle=np.zeros(1, np.float32),
                   center=(50.0, 50.0))
    ann = annotate_tpv(img, kp, font_scale=MIN_FONT_SCALE)
    b = ann.label_boxes[1]
    assert label_height(MIN_FONT_SCALE) <= b[3] - b[1] <= label_height(MIN_FONT_SCALE) + 1


# ---- the planner's requests -------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["gemini", "openai"])
def test_a_1080p_request_is_small_and_its_tokens_are_estimated(hd_set, kind):
    ds, mem = hd_set
    with LimitedVLM(limit=20_000_000) as srv:
        client = client_for(kind, srv)
        with open_retriever(str(mem), k=5, lambda_=0.5) as ret:
            planner = TPVPlanner(client, ret)
            rec = ds.records[0]
            plan = planner.plan(frame_input(ds, rec), keypoints=rec.keypoints)
        assert plan.ok, plan.error
        assert len(srv.requests) == 1 and srv.refused == 0
        imgs = sent_images(srv.requests[0])
        assert len(imgs) == 1 + len(plan.retrieved) == 6
        for mime, data in imgs:
            assert mime == "image/jpeg"
            assert max(image_size(ImagePart(data, mime))) <= 1024
        assert plan.annotated.shape[:2] == (576, 1024)  # the labels were drawn at this size
        req = plan.request
        assert req["frame_size"] == [1920, 1080] and req["image_size"] == [1024, 576]
        assert req["bytes"] >= len(srv.requests[0].raw)  # the estimate never under-counts
        assert req["bytes"] < 1.5 * len(srv.requests[0].raw)
        per = gemini_image_tokens if kind == "gemini" else patch_image_tokens
        want = sum(per(*image_size(ImagePart(d, m))) for m, d in imgs)
        assert req["tokens_estimate"]["images"] == want and req["provider"] == kind
        assert plan.usage.input_tokens == 100  # the provider's own count, kept beside it
        assert set(plan.timings) >= {"retrieval", "annotation", "encoding", "vlm"}


def test_stored_examples_are_decoded_and_encoded_once(hd_set):
    ds, mem = hd_set
    with LimitedVLM(limit=20_000_000) as srv, open_retriever(str(mem), k=4, lambda_=0.5) as ret:
        planner = TPVPlanner(client_for("openai", srv), ret)
        decoded = []
        real = ret.image

        def counting(ref):
            decoded.append(ref)
            return real(ref)

        ret.image = counting
        rec = ds.records[1]
        first = planner.plan(frame_input(ds, rec), keypoints=rec.keypoints)
        n = len(decoded)
        assert first.ok and 0 < n <= 2 * 4  # the leave-one-out check + the example image
        again = planner.plan(frame_input(ds, rec), keypoints=rec.keypoints)
        assert again.ok and len(decoded) == n  # nothing decoded or encoded a second time
        assert planner.encoded.hits >= 4
        a, b = (sent_images(r) for r in srv.requests)
        assert a == b  # the same bytes: a response cache keyed on them hits


@pytest.mark.parametrize("kind", ["gemini", "openai"])
def test_an_oversized_request_is_fitted_never_refused_by_the_server(hd_set, kind):
    ds, mem = hd_set
    rec = ds.records[2]
    inp = frame_input(ds, rec)
    # the size this request has at the default budget, then a server that takes 60 % of it
    with LimitedVLM(limit=20_000_000) as srv, open_retriever(str(mem), k=5, lambda_=0.5) as ret:
        full = TPVPlanner(client_for(kind, srv), ret).plan(inp, keypoints=rec.keypoints)
    limit = int(0.6 * full.request["bytes"])
    with LimitedVLM(limit=limit) as srv, open_retriever(str(mem), k=5, lambda_=0.5) as ret:
        plan = TPVPlanner(client_for(kind, srv, max_request_bytes=limit), ret).plan(
            inp, keypoints=rec.keypoints)
        assert plan.ok, plan.error
        assert srv.refused == 0 and len(srv.requests) == 1
        assert len(srv.requests[0].raw) <= plan.request["bytes"] <= limit
        assert plan.request["fit_steps"] and plan.request["limit"] == limit
        b = plan.request["image_budget"]
        assert b["quality"] < 85 or b["max_side"] < 1024 or plan.request["dropped_examples"]
        assert len(plan.retrieved) == plan.request["examples"]


def test_a_request_that_cannot_fit_is_a_clear_error_and_nothing_is_sent(hd_set):
    ds, mem = hd_set
    rec = ds.records[0]
    with LimitedVLM(limit=4096) as srv, open_retriever(str(mem), k=3, lambda_=0.5) as ret:
        plan = TPVPlanner(client_for("gemini", srv, max_request_bytes=4096), ret).plan(
            frame_input(ds, rec), keypoints=rec.keypoints)
        assert not plan.ok and "VLMRequestTooLarge" in plan.error
        assert "even without examples" in plan.error and "--max-request-mb" in plan.error
        assert srv.requests == []


@pytest.mark.parametrize("kind", ["gemini", "openai"])
def test_the_client_refuses_an_oversized_conversation_before_sending(kind):
    big = ImagePart(b"\xff\xd8" + bytes(300_000), "image/jpeg")
    conv = Conversation(system="s", turns=(Turn("user", "look", (big,)),))
    assert request_bytes(conv) > 400_000
    with LimitedVLM(limit=10**9) as srv:
        client = client_for(kind, srv, max_request_bytes=200_000)
        with pytest.raises(VLMRequestTooLarge, match="over the provider's limit") as e:
            client.complete(conv)
        assert e.value.limit == 200_000 and srv.requests == []
    with pytest.raises(ValueError, match="max_request_bytes"):
        make_client("openai", "m", base_url="http://127.0.0.1:9/v1", max_request_bytes=10)


def test_fit_request_order_quality_then_size_then_examples():
    """The documented order: quality steps to the minimum, then smaller sides to the minimum,
    then the least relevant examples; the report says each step."""
    seen = []

    def build(budget, n):
        seen.append((budget.quality, budget.max_side, n))
        size = budget.quality * 1000 + (budget.max_side or 0) * 100 + n * 50_000
        img = ImagePart(b"\xff\xd8" + bytes(size), "image/jpeg")
        return Conversation(system="", turns=(Turn("user", "x", (img,)),)), None

    base = ImageBudget(max_side=1000, min_side=500, quality=85, min_quality=45)
    _, _, rep = fit_request(build, base, 3, 200_000, frame_size=(2000, 1000), what="t")
    qualities = [q for q, s, n in seen if s == 1000 and n == 3]
    assert qualities == [85, 75, 65, 55, 45]
    sides = [s for q, s, n in seen if n == 3 and q == 45]
    assert sides == [1000, 800, 640, 512, 500]
    assert [n for q, s, n in seen if s == 500 and q == 45] == [3, 2, 1]
    assert rep.examples == 1 and rep.dropped_examples == 2 and rep.budget.max_side == 500
    assert rep.steps[-1].startswith("1 example(s)")


def test_cli_image_options(run_cli, tpv_dataset_dir, tmp_path):
    r = run_cli("eval", "tpv", str(tpv_dataset_dir), "--vlm", "openai", "--model", "m",
                "--base-url", "http://127.0.0.1:9/v1", "--image-quality", "150", "--out",
                str(tmp_path / "o"))
    assert r.code == 2 and "quality must be an integer in 1..100" in r.err
    r = run_cli("eval", "tpv", str(tpv_dataset_dir), "--vlm", "openai", "--model", "m",
                "--base-url", "http://127.0.0.1:9/v1", "--max-request-mb", "0.001", "--out",
                str(tmp_path / "o"))
    assert r.code == 2 and "--max-request-mb" in r.err


def test_eval_rows_record_request_size_and_estimate(run_cli, tpv_dataset_dir, tpv_memory_dir,
                                                    tmp_path):
    with LimitedVLM(limit=20_000_000) as srv:
        r = run_cli("eval", "tpv", str(tpv_dataset_dir), "--vlm", "openai", "--model", "m",
                    "--base-url", srv.url + "/v1", "--memory", str(tpv_memory_dir), "--k", "3",
                    "--runs", "1", "--limit", "2", "--image-max-side", "320", "--out",
                    str(tmp_path / "o"))
        assert r.code == 0, r.err
        for req in srv.requests:
            assert all(max(image_size(ImagePart(d, m))) <= 320 for m, d in sent_images(req))
    rows = [json.loads(x) for x in (tmp_path / "o" / "results.jsonl").read_text().splitlines()]
    assert len(rows) == 2
    for row in rows:
        assert 0 < row["request_bytes"] < 400_000
        assert row["input_tokens_estimate"] > 0 and row["input_tokens"] == 100


def test_dry_run_sizes_images_like_the_run(run_cli, hd_set):
    ds, mem = hd_set
    r = run_cli("eval", "tpv", str(ds.root), "--vlm", "gemini", "--memory", str(mem),
                "--k", "2", "--runs", "1", "--limit", "1", "--dry-run", "--out", "unused")
    assert r.code == 0, r.err
    doc = json.loads(r.out)
    assert doc["images"] == 3 and doc["image_tokens_estimate"] == 3 * 2 * 258
    r = run_cli("eval", "tpv", str(ds.root), "--vlm", "gemini", "--memory", str(mem),
                "--k", "2", "--runs", "1", "--limit", "1", "--dry-run", "--image-max-side",
                "384", "--out", "unused")
    assert json.loads(r.out)["image_tokens_estimate"] == 3 * 258


def test_tpv_input_of_any_size_is_planned_at_the_budget():
    """A frame smaller than the budget is sent as it is (no enlargement, no copy)."""
    img = np.zeros((240, 320, 3), np.uint8)
    img[:, :] = (90, 90, 90)
    mask = np.ones((240, 320), bool)
    with LimitedVLM(limit=20_000_000) as srv:
        planner = TPVPlanner(client_for("openai", srv))
        plan = planner.plan(TPVInput(image=img, robot_xy=(160, 200), goal=(160, 40, 8),
                                     floor_mask=mask))
        assert plan.request["image_size"] == [320, 240], plan.error
        (mime, data), = sent_images(srv.requests[0])
        assert image_size(ImagePart(data, mime)) == (320, 240)


def test_fpv_decisions_are_sized_and_fitted_too():
    """The FPV planner sends its frame at the budget, JPEG, and fits a request over the limit
    (quality first) instead of sending it."""
    from select2plan.envs.fpv import CommandSet
    from select2plan.envs.fpv_offline import OfflineFPVEnv
    from select2plan.memory.episodic import EpisodicMemory
    from select2plan.planners.fpv import FPVPlanner

    env = OfflineFPVEnv(seed=0)
    ep = env.episodes(scene_types=["kitchen"], objects=("Fridge", "Toaster"), scenes="novel",
                      n=1, seed=1)[0]
    obs = env.reset(ep)
    cmds = CommandSet.default()
    answer = json.dumps({"current_command": 1, "next_command": 0, "explanation": "e",
                         "objects": []})

    def decide(limit: int | None, budget: ImageBudget):
        srv = LoopbackServer(lambda req: openai_answer(answer))
        with srv:
            kw = {} if limit is None else {"max_request_bytes": limit}
            planner = FPVPlanner(client_for("openai", srv, **kw), cmds, image_budget=budget)
            mem = EpisodicMemory(commands=cmds, horizon=float(obs.agent.horizon))
            return planner.decide(obs, ep.target, mem, 0), list(srv.requests)

    png = ImageBudget(max_side=None, format="png", min_side=16)
    big, reqs = decide(None, OPENAI_IMAGE_BUDGET.with_(quality=100, min_quality=45))
    assert big.command == 1 and sent_images(reqs[0])[0][0] == "image/jpeg"
    limit = int(0.5 * big.request["bytes"])
    fitted, reqs = decide(limit, OPENAI_IMAGE_BUDGET.with_(quality=100, min_quality=45))
    assert fitted.command == 1 and fitted.request["fit_steps"]
    assert len(reqs) == 1 and len(reqs[0].raw) <= fitted.request["bytes"] <= limit
    assert fitted.request["image_budget"]["quality"] < 100
    assert decide(None, png)[0].request["image_budget"]["format"] == "png"


def test_encoded_images_shared_by_threads():
    """An evaluation plans several frames at once with one planner: the cache holds up."""
    from concurrent.futures import ThreadPoolExecutor

    cache = EncodedImages(max_entries=3)
    img = np.full((40, 60, 3), 9, np.uint8)

    def use(i: int) -> bytes:
        return cache.get(f"ref-{i % 5}", OPENAI_IMAGE_BUDGET, lambda: img).data

    with ThreadPoolExecutor(8) as pool:
        out = list(pool.map(use, range(400)))
    assert len(set(out)) == 1 and len(cache) <= 3 and cache.hits + cache.misses == 400


def test_a_fail_fast_client_keeps_its_inner_clients_budget_limit_and_provider():
    """The factory's wrapper (used by `plan tpv`, `demo`, the ROS node) passes on what the
    planner sizes requests by."""
    from select2plan.factory import FailFastClient
    from select2plan.vlm.images import client_image_budget, client_provider, client_request_limit

    inner = make_client("gemini", "gemini-2.5-flash", base_url="http://127.0.0.1:9",
                        api_key="k", image_budget=ImageBudget(max_side=640),
                        max_request_bytes=123_456)
    wrapped = FailFastClient(inner)
    assert client_image_budget(wrapped).max_side == 640
    assert client_request_limit(wrapped) == 123_456 and client_provider(wrapped) == "gemini"
