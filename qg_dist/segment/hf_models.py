"""The Hugging Face models behind the ``grounded-sam`` segmenter, loaded from local folders only.

Layout of the models folder (``models_dir`` or ``$QG_MODELS_DIR``)::

    <models_dir>/
      grounding-dino/   GroundingDinoForObjectDetection + its processor (tokenizer and image processor)
      sam/              SamModel + SamProcessor                         (or)
      sam2/             Sam2Model (its preprocessor_config.json / processor_config.json is optional)

When both ``sam2/`` and ``sam/`` exist, ``sam2/`` is used. Everything is read with ``local_files_only=True``
under ``HF_HUB_OFFLINE=1``: nothing is ever downloaded at run time. A missing or incomplete folder raises
``QGInputError`` saying what to put where.

Two stateful wrappers, used by ``qg_dist.segment.grounded_sam``:

* ``GroundingDino.detect(images, prompt, ...)`` -> per image, boxes [n, 4] xyxy pixels and scores [n].
* ``SamPrompter.embed(images)`` then ``SamPrompter.masks(embedding, boxes)`` -> bool [n, H, W] per image.

Notes
-----
SAM 2's image processor in transformers needs torchvision; to keep the CPU install small, ``sam2/`` is
preprocessed here instead (resize to the model's square input, rescale, normalise with the folder's
image_mean / image_std, ImageNet values when the folder has none), which is what that processor does.
"""

from __future__ import annotations

import contextlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from qg_dist.errors import QGInputError

GROUNDING_DINO_DIR = "grounding-dino"
SAM_DIR = "sam"
SAM2_DIR = "sam2"



def save_command(root: str | os.PathLike | None = None) -> str:
    """One shell line that fills a models folder on a machine with internet (with transformers installed)."""
    d = repr(os.path.abspath(root)) if root is not None else "'DIR'"
    return (
        "python -c \"from transformers import AutoProcessor as P, AutoModelForZeroShotObjectDetection as G, "
        f"SamModel as S; d={d}; g='IDEA-Research/grounding-dino-tiny'; s='facebook/sam-vit-base'; "
        "P.from_pretrained(g).save_pretrained(d+'/grounding-dino'); "
        "G.from_pretrained(g).save_pretrained(d+'/grounding-dino'); "
        "P.from_pretrained(s).save_pretrained(d+'/sam'); S.from_pretrained(s).save_pretrained(d+'/sam')\""
    )


def layout_help(root: str | os.PathLike | None = None) -> str:
    """What the models folder must hold and how to fill it (one line, for QGInputError)."""
    where = "DIR: the models folder, " if root is None else ""
    return (
        "the models folder must hold grounding-dino/ (a Grounding DINO model saved with save_pretrained, e.g. "
        "IDEA-Research/grounding-dino-tiny or -base, with its processor) and sam/ (SamModel + SamProcessor, e.g. "
        "facebook/sam-vit-base, -large or -huge) or sam2/ (Sam2Model, e.g. facebook/sam2.1-hiera-tiny); "
        f"fill it on a machine with internet ({where}then copy it here) with: {save_command(root)}"
    )


_WEIGHT_FILES = ("model.safetensors", "model.safetensors.index.json", "pytorch_model.bin",
                 "pytorch_model.bin.index.json")
_PROCESSOR_FILES = ("processor_config.json", "preprocessor_config.json")
_TOKENIZER_FILES = ("tokenizer.json", "vocab.txt")
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class ModelFolders:
    root: Path
    grounding_dino: Path
    sam: Path
    sam_kind: str  # "sam" or "sam2"


def resolve_models_dir(models_dir: str | os.PathLike | None) -> Path:
    """``models_dir``, else ``$QG_MODELS_DIR``; QGInputError when neither is set or the folder is missing."""
    if models_dir is None:
        models_dir = os.environ.get("QG_MODELS_DIR") or None
    if models_dir is None:
        raise QGInputError(None, "grounded-sam needs local model weights: pass models_dir or set QG_MODELS_DIR; "
                                 + layout_help())
    root = Path(models_dir).expanduser()
    if not root.is_dir():
        raise QGInputError(root, f"models folder not found; {layout_help(root)}")
    return root


def _missing(folder: Path, *, tokenizer: bool, processor: bool) -> list[str]:
    need = []
    if not (folder / "config.json").is_file():
        need.append("config.json")
    if not any((folder / f).is_file() for f in _WEIGHT_FILES):
        need.append("weights (model.safetensors or pytorch_model.bin)")
    if processor and not any((folder / f).is_file() for f in _PROCESSOR_FILES):
        need.append("processor_config.json or preprocessor_config.json")
    if tokenizer and not any((folder / f).is_file() for f in _TOKENIZER_FILES):
        need.append("tokenizer files (tokenizer.json or vocab.txt)")
    return need


def _model_type(folder: Path) -> str | None:
    try:
        return json.loads((folder / "config.json").read_text()).get("model_type")
    except (OSError, ValueError):
        return None


def check_grounding_dino(root: Path) -> Path:
    """``root/grounding-dino``, checked without loading anything (QGInputError naming what it lacks)."""
    gd = root / GROUNDING_DINO_DIR
    if not gd.is_dir():
        raise QGInputError(gd, f"missing; {layout_help(root)}")
    if need := _missing(gd, tokenizer=True, processor=True):
        raise QGInputError(gd, f"incomplete, lacks {', '.join(need)}; {layout_help(root)}")
    if (mt := _model_type(gd)) != "grounding-dino":
        raise QGInputError(gd / "config.json", f"model_type is {mt!r}, expected 'grounding-dino'; {layout_help(root)}")
    return gd


def check_model_folders(root: Path) -> ModelFolders:
    """Check the layout without loading anything; QGInputError naming the folder and what it lacks."""
    gd = check_grounding_dino(root)
    if (root / SAM2_DIR).is_dir():
        sam, kind, expect, processor = root / SAM2_DIR, "sam2", "sam2", False
    elif (root / SAM_DIR).is_dir():
        sam, kind, expect, processor = root / SAM_DIR, "sam", "sam", True
    else:
        raise QGInputError(root / SAM_DIR, f"missing (and no sam2/ beside it); {layout_help(root)}")
    if need := _missing(sam, tokenizer=False, processor=processor):
        raise QGInputError(sam, f"incomplete, lacks {', '.join(need)}; {layout_help(root)}")
    if (mt := _model_type(sam)) != expect:
        raise QGInputError(sam / "config.json", f"model_type is {mt!r}, expected {expect!r}; {layout_help(root)}")
    return ModelFolders(root, gd, sam, kind)


_OFFLINE_ENV = {
    "HF_HUB_OFFLINE": "1",
    "TRANSFORMERS_OFFLINE": "1",
    # transformers 5 "kernelizes" models on load by default, fetching kernels from the Hub: never.
    "USE_HUB_KERNELS": "NO",
}


@contextlib.contextmanager
def hf_offline() -> Iterator[None]:
    """HF_HUB_OFFLINE=1, TRANSFORMERS_OFFLINE=1, USE_HUB_KERNELS=NO for the duration (restored afterwards).

    huggingface_hub reads HF_HUB_OFFLINE when first imported, so transformers is imported inside this context
    by the loaders; every load also passes ``local_files_only=True`` with a local folder, which never asks the Hub.
    """
    old = {k: os.environ.get(k) for k in _OFFLINE_ENV}
    os.environ.update(_OFFLINE_ENV)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def import_transformers():
    """``(torch, transformers)``; QGInputError pointing at the [segment] extra when they are not installed."""
    try:
        import torch
        import transformers
    except ImportError as e:
        raise QGInputError(None, f"grounded-sam needs torch and transformers ({e}): pip install 'qg-dist[segment]'"
                           ) from e
    return torch, transformers


def resolve_device(device: str) -> str:
    """``device`` as given, except cuda when no CUDA device is available, which falls back to cpu."""
    torch, _ = import_transformers()
    if str(device).startswith("cuda") and not torch.cuda.is_available():
        return "cpu"
    return str(device)


def _load(folder: Path, fn, *args, **kw):
    try:
        with hf_offline():
            return fn(str(folder), *args, local_files_only=True, **kw)
    except QGInputError:
        raise
    except Exception as e:  # corrupt or foreign files: report them as the user's input, one line
        msg = " ".join(str(e).split())[:300]
        raise QGInputError(folder, f"could not load ({type(e).__name__}: {msg}); {layout_help(folder.parent)}") from e


class GroundingDino:
    """Grounding DINO: (images, one text prompt) -> boxes per image."""

    def __init__(self, folder: Path, device: str):
        torch, tf = import_transformers()
        self.device = device
        self.processor = _load(folder, tf.AutoProcessor.from_pretrained)
        self.model = _load(folder, tf.AutoModelForZeroShotObjectDetection.from_pretrained).to(device).eval()

    def detect(self, images: Sequence[Any], prompt: str, *, box_threshold: float, text_threshold: float,
               max_boxes: int) -> list[tuple[Any, Any]]:
        """Per image: ``(boxes [n, 4] float32 xyxy in that image's pixels, scores [n])``, best first, n <= max_boxes.

        A box is kept when its score (max token probability) exceeds ``box_threshold`` and at least one word of
        the prompt scores above ``text_threshold`` for it (Grounding DINO would print a non-empty phrase).
        """
        import torch

        inputs = self.processor(images=list(images), text=[prompt] * len(images), return_tensors="pt").to(self.device)
        with torch.inference_mode():
            outputs = self.model(**inputs)
        sizes = [(im.height, im.width) for im in images]
        results = self.processor.post_process_grounded_object_detection(
            outputs, inputs["input_ids"], threshold=box_threshold, text_threshold=text_threshold, target_sizes=sizes
        )
        out = []
        for (h, w), r in zip(sizes, results):
            scores, boxes = r["scores"].float().cpu(), r["boxes"].float().cpu()
            named = torch.tensor([bool(str(t).replace(".", "").strip()) for t in r["text_labels"]], dtype=torch.bool)
            scores, boxes = scores[named], boxes[named]
            order = torch.argsort(scores, descending=True, stable=True)[:max_boxes]
            boxes = boxes[order]
            boxes[:, 0::2] = boxes[:, 0::2].clamp(0, w)
            boxes[:, 1::2] = boxes[:, 1::2].clamp(0, h)
            out.append((boxes, scores[order]))
        return out


class SamPrompter:
    """SAM-family box prompter: image embeddings once per image, then one mask per box."""

    def embed(self, images: Sequence[Any]) -> list[Any]:
        """One opaque embedding per image (PIL RGB images of any size)."""
        raise NotImplementedError

    def masks(self, embedding: Any, boxes) -> Any:
        """bool tensor [n, H, W] for ``boxes`` [n, 4] (xyxy, pixels of the embedded image), n >= 1.

        Of SAM's three multimask outputs per box, the one with the highest predicted IoU is kept.
        """
        raise NotImplementedError


def _best_of(pred_masks, iou_scores):
    """pred_masks [1, n, k, h, w], iou [1, n, k] -> [n, 1, h, w] with the mask of highest predicted IoU per box."""
    import torch

    best = iou_scores[0].argmax(-1)  # [n]
    return pred_masks[0, torch.arange(best.shape[0], device=best.device), best][:, None]


class HfSam(SamPrompter):
    """SamModel with SamProcessor (resize longest edge, pad to square; masks un-padded and resized back)."""

    def __init__(self, folder: Path, device: str):
        torch, tf = import_transformers()
        self.device = device
        self.processor = _load(folder, tf.SamProcessor.from_pretrained)
        self.model = _load(folder, tf.SamModel.from_pretrained).to(device).eval()
        self.dtype = next(self.model.parameters()).dtype

    def embed(self, images):
        import torch

        inputs = self.processor(images=list(images), return_tensors="pt")
        with torch.inference_mode():
            emb = self.model.get_image_embeddings(inputs["pixel_values"].to(self.device, self.dtype))
        orig, resh = inputs["original_sizes"].tolist(), inputs["reshaped_input_sizes"].tolist()
        return [(emb[i : i + 1], tuple(orig[i]), tuple(resh[i])) for i in range(len(images))]

    def masks(self, embedding, boxes):
        import torch

        emb, (h, w), (rh, rw) = embedding
        scale = torch.tensor([rw / w, rh / h, rw / w, rh / h], dtype=torch.float32)
        prompts = (boxes.float() * scale)[None].to(self.device, self.dtype)  # [1, n, 4] in the resized frame
        with torch.inference_mode():
            out = self.model(image_embeddings=emb, input_boxes=prompts, multimask_output=True)
        best = _best_of(out.pred_masks, out.iou_scores).float().cpu()
        return self.processor.post_process_masks([best], [(h, w)], [(rh, rw)])[0][:, 0]


class HfSam2(SamPrompter):
    """Sam2Model, preprocessed here (square resize, no padding): see the module Notes."""

    def __init__(self, folder: Path, device: str):
        torch, tf = import_transformers()
        if not hasattr(tf, "Sam2Model"):
            raise QGInputError(folder, f"sam2/ needs transformers >= 4.56 (installed {tf.__version__}); "
                                       "use sam/ instead")
        self.device = device
        self.model = _load(folder, tf.Sam2Model.from_pretrained).to(device).eval()
        self.dtype = next(self.model.parameters()).dtype
        cfg = _image_processor_config(folder)
        size = cfg.get("size") or {}
        side = int(self.model.config.prompt_encoder_config.image_size)
        self.size = (int(size.get("height", side)), int(size.get("width", side)))
        self.mean = torch.tensor(cfg.get("image_mean") or IMAGENET_MEAN, dtype=torch.float32)[:, None, None]
        self.std = torch.tensor(cfg.get("image_std") or IMAGENET_STD, dtype=torch.float32)[:, None, None]
        self.rescale = float(cfg.get("rescale_factor", 1 / 255))

    def embed(self, images):
        import torch
        from PIL import Image

        h, w = self.size
        px = []
        for im in images:
            a = np.asarray(im.convert("RGB").resize((w, h), Image.BILINEAR), np.float32) * self.rescale
            px.append((torch.from_numpy(a).permute(2, 0, 1) - self.mean) / self.std)
        with torch.inference_mode():
            emb = self.model.get_image_embeddings(torch.stack(px).to(self.device, self.dtype))
        return [([e[i : i + 1] for e in emb], (im.height, im.width)) for i, im in enumerate(images)]

    def masks(self, embedding, boxes):
        import torch
        import torch.nn.functional as F

        emb, (h, w) = embedding
        th, tw = self.size
        scale = torch.tensor([tw / w, th / h, tw / w, th / h], dtype=torch.float32)
        prompts = (boxes.float() * scale)[None].to(self.device, self.dtype)
        with torch.inference_mode():
            out = self.model(image_embeddings=emb, input_boxes=prompts, multimask_output=True)
        best = _best_of(out.pred_masks, out.iou_scores).float().cpu()
        return F.interpolate(best, (h, w), mode="bilinear", align_corners=False)[:, 0] > 0.0


def _image_processor_config(folder: Path) -> dict:
    for name, key in (("preprocessor_config.json", None), ("processor_config.json", "image_processor")):
        p = folder / name
        if p.is_file():
            try:
                d = json.loads(p.read_text())
            except ValueError as e:
                raise QGInputError(p, f"not valid JSON ({e})") from e
            d = d.get(key, {}) if key else d
            if isinstance(d, dict) and d:
                return d
    return {}


def load_sam(folders: ModelFolders, device: str) -> SamPrompter:
    return HfSam2(folders.sam, device) if folders.sam_kind == "sam2" else HfSam(folders.sam, device)
