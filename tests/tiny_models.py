"""Tiny randomly initialised Grounding DINO / SAM / SAM 2 models, saved in the grounded-sam folder layout.

The real config classes with tiny dimensions (a few layers, hidden sizes 8..32, 64-px SAM inputs, Grounding
DINO resizing to a 128-px shortest edge, the least that keeps its coarsest feature level above 1 x 1), so tests
run the real loading and inference code without downloading anything. Grounding DINO's text backbone is a
1-layer BERT with a hand-written WordPiece vocab: its special tokens sit at BERT's ids ([CLS] 101, [SEP] 102,
'.' 1012, '?' 1029) because Grounding DINO hard-codes those ids to split phrases.

    build_tiny_models(root, sam="sam")   -> root/grounding-dino/, root/sam/
    build_tiny_models(root, sam="sam2")  -> root/grounding-dino/, root/sam2/
"""

from __future__ import annotations

import json
from pathlib import Path

WORDS = ["a", "the", "red", "blue", "green", "chair", "table", "car", "tree", "lamp", "sofa", "plant", "building", ","]
_SPECIAL = {0: "[PAD]", 100: "[UNK]", 101: "[CLS]", 102: "[SEP]", 103: "[MASK]", 1012: ".", 1029: "?"}


def tiny_vocab() -> list[str]:
    """1030 tokens: BERT's special ids in place, WORDS from id 104, unused fillers elsewhere."""
    words = iter(WORDS)
    vocab = []
    for i in range(1030):
        if i in _SPECIAL:
            vocab.append(_SPECIAL[i])
        else:
            w = next(words, None) if i >= 104 else None
            vocab.append(w or f"[unused{i}]")
    return vocab


def save_tiny_grounding_dino(folder: Path, seed: int = 0) -> Path:
    import torch
    from transformers import (BertConfig, BertTokenizerFast, GroundingDinoConfig, GroundingDinoForObjectDetection,
                              GroundingDinoProcessor, SwinConfig)
    from transformers.models.grounding_dino.image_processing_pil_grounding_dino import GroundingDinoImageProcessorPil

    folder = Path(folder)
    vocab_dir = folder.parent / f".{folder.name}-vocab"
    vocab_dir.mkdir(parents=True, exist_ok=True)
    (vocab_dir / "vocab.txt").write_text("\n".join(tiny_vocab()) + "\n")
    tokenizer = BertTokenizerFast.from_pretrained(str(vocab_dir), do_lower_case=True)

    swin = SwinConfig(image_size=64, patch_size=4, embed_dim=8, depths=[1, 1, 1, 1], num_heads=[1, 1, 1, 1],
                      window_size=2, out_indices=[2, 3, 4], drop_path_rate=0.0)
    bert = BertConfig(vocab_size=len(tiny_vocab()), hidden_size=16, num_hidden_layers=1, num_attention_heads=2,
                      intermediate_size=32, max_position_embeddings=64)
    config = GroundingDinoConfig(
        backbone_config=swin, text_config=bert, d_model=32,  # d_model: GroupNorm(32, d_model) needs a multiple of 32
        encoder_layers=1, decoder_layers=2,  # 2 decoder layers: the bbox-head weight tying needs a second one
        encoder_ffn_dim=32, decoder_ffn_dim=32, encoder_attention_heads=2, decoder_attention_heads=2,
        num_queries=12, max_text_len=32, encoder_n_points=2, decoder_n_points=2, dropout=0.0, fusion_droppath=0.0,
    )
    torch.manual_seed(seed)
    model = GroundingDinoForObjectDetection(config).eval()
    with torch.no_grad():  # random class logits are ~N(0, d_model) and saturate every score at 1.0; shrunk, the
        model.model.decoder.layer_norm.weight.mul_(0.1)  # box scores spread over ~(0.5, 0.9), so thresholds matter
    image_processor = GroundingDinoImageProcessorPil(size={"shortest_edge": 128, "longest_edge": 192})
    processor = GroundingDinoProcessor(image_processor=image_processor, tokenizer=tokenizer)
    model.save_pretrained(str(folder))
    processor.save_pretrained(str(folder))
    return folder


def save_tiny_sam(folder: Path, seed: int = 1) -> Path:
    import torch
    from transformers import (SamConfig, SamMaskDecoderConfig, SamModel, SamProcessor, SamPromptEncoderConfig,
                              SamVisionConfig)
    from transformers.models.sam.image_processing_pil_sam import SamImageProcessorPil

    vision = SamVisionConfig(hidden_size=32, output_channels=32, num_hidden_layers=2, num_attention_heads=2,
                             image_size=64, patch_size=8, window_size=4, global_attn_indexes=[1], mlp_dim=64,
                             num_pos_feats=16)  # num_pos_feats = output_channels / 2
    prompt = SamPromptEncoderConfig(hidden_size=32, image_size=64, patch_size=8)
    decoder = SamMaskDecoderConfig(hidden_size=32, mlp_dim=64, num_hidden_layers=2, num_attention_heads=2,
                                   iou_head_hidden_dim=32)
    torch.manual_seed(seed)
    model = SamModel(SamConfig(vision_config=vision, prompt_encoder_config=prompt, mask_decoder_config=decoder)).eval()
    image_processor = SamImageProcessorPil(size={"longest_edge": 64}, pad_size={"height": 64, "width": 64},
                                           mask_size={"longest_edge": 16}, mask_pad_size={"height": 16, "width": 16})
    model.save_pretrained(str(folder))
    SamProcessor(image_processor=image_processor).save_pretrained(str(folder))
    return Path(folder)


def save_tiny_sam2(folder: Path, seed: int = 2) -> Path:
    """Sam2Model only, plus a preprocessor_config.json written by hand: transformers' Sam2ImageProcessor needs
    torchvision, which this project does not install (the segmenter preprocesses SAM 2 input itself)."""
    import torch
    from transformers import (Sam2Config, Sam2HieraDetConfig, Sam2MaskDecoderConfig, Sam2Model,
                              Sam2PromptEncoderConfig, Sam2VisionConfig)

    backbone = Sam2HieraDetConfig(hidden_size=8, image_size=64, blocks_per_stage=[1, 1, 2, 1],
                                  embed_dim_per_stage=[8, 16, 32, 64], num_attention_heads_per_stage=[1, 1, 1, 1],
                                  window_size_per_stage=[4, 4, 4, 4], global_attention_blocks=[3],  # not a stage's 1st
                                  window_positional_embedding_background_size=[4, 4])
    vision = Sam2VisionConfig(backbone_config=backbone, backbone_channel_list=[64, 32, 16, 8],
                              backbone_feature_sizes=[[16, 16], [8, 8], [4, 4]], fpn_hidden_size=32)
    prompt = Sam2PromptEncoderConfig(hidden_size=32, image_size=64, patch_size=16, mask_input_channels=4)
    decoder = Sam2MaskDecoderConfig(hidden_size=32, mlp_dim=64, num_hidden_layers=2, num_attention_heads=2,
                                    iou_head_hidden_dim=32)
    torch.manual_seed(seed)
    config = Sam2Config(vision_config=vision, prompt_encoder_config=prompt, mask_decoder_config=decoder)
    model = Sam2Model(config).eval()
    model.save_pretrained(str(folder))
    (Path(folder) / "preprocessor_config.json").write_text(json.dumps({
        "image_processor_type": "Sam2ImageProcessor", "size": {"height": 64, "width": 64},
        "image_mean": [0.485, 0.456, 0.406], "image_std": [0.229, 0.224, 0.225], "rescale_factor": 1 / 255,
    }))
    return Path(folder)


def build_tiny_models(root: Path, *, sam: str = "sam") -> Path:
    """root/grounding-dino/ + root/sam/ (sam="sam") or root/sam2/ (sam="sam2"); returns root."""
    root = Path(root)
    save_tiny_grounding_dino(root / "grounding-dino")
    if sam == "sam":
        save_tiny_sam(root / "sam")
    elif sam == "sam2":
        save_tiny_sam2(root / "sam2")
    else:
        raise ValueError(f"sam must be 'sam' or 'sam2', got {sam!r}")
    return root
