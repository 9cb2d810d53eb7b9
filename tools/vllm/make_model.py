#!/usr/bin/env python3
"""Builds a tiny, randomly initialised Qwen3-VL for `make test-vllm` (tools/vllm/test.sh).

Nothing is downloaded: the transformers config (tiny text and vision towers with Qwen3-VL's
interleaved multimodal RoPE and a deepstack layer), a byte-level BPE tokenizer trained here
on a few kilobytes of text with Qwen's pre-tokenizer pattern and special tokens, a ChatML
chat template that puts `<|vision_start|><|image_pad|><|vision_end|>` where an image goes,
and the image and video processor configs. The weights are random (seeded), so the model's
replies are noise: the test checks the serving path (request shapes, the constraint, the
context, restarts), never what the model says.

usage: make_model.py OUT_DIR [--seed 0]
"""

import argparse
import json
import os
import sys

# Qwen2/Qwen3's pre-tokenizer split pattern (their tokenizer.json).
QWEN_SPLIT = (
    r"(?i:'s|'t|'re|'ve|'m|'ll|'d)|[^\r\n\p{L}\p{N}]?\p{L}+|\p{N}| ?[^\s\p{L}\p{N}]+[\r\n]*"
    r"|\s*[\r\n]+|\s+(?!\S)|\s+"
)

# Qwen3-VL's special tokens, in their order (ids follow the trained vocabulary).
SPECIAL = [
    "<|endoftext|>",
    "<|im_start|>",
    "<|im_end|>",
    "<|object_ref_start|>",
    "<|object_ref_end|>",
    "<|box_start|>",
    "<|box_end|>",
    "<|quad_start|>",
    "<|quad_end|>",
    "<|vision_start|>",
    "<|vision_end|>",
    "<|vision_pad|>",
    "<|image_pad|>",
    "<|video_pad|>",
]
# Added as ordinary (not special) tokens, as Qwen3 does, so that reasoning parsers see them.
ADDED = ["<think>", "</think>", "<tool_call>", "</tool_call>"]

# ChatML as Qwen3-VL's template writes it, text and image parts only; `enable_thinking`
# (curate's follow-up sends it) writes the empty think block of a hybrid model.
CHAT_TEMPLATE = (
    "{%- for message in messages -%}"
    "<|im_start|>{{ message['role'] }}\n"
    "{%- if message['content'] is string -%}{{ message['content'] }}"
    "{%- else -%}{%- for part in message['content'] -%}"
    "{%- if part['type'] == 'image' or part['type'] == 'image_url' or 'image' in part -%}"
    "<|vision_start|><|image_pad|><|vision_end|>"
    "{%- elif part['type'] == 'text' -%}{{ part['text'] }}"
    "{%- endif -%}{%- endfor -%}{%- endif -%}"
    "<|im_end|>\n"
    "{%- endfor -%}"
    "{%- if add_generation_prompt -%}<|im_start|>assistant\n"
    "{%- if enable_thinking is defined and enable_thinking is false -%}<think>\n\n</think>\n\n{%- endif -%}"
    "{%- endif -%}"
)

CORPUS = """Look at the region outlined in RED in this indoor room photo.
Think step by step: identify the object primarily enclosed by the outlined region.
Determine whether the label is a reasonable semantic label for that object based on its
appearance and the surrounding scene. Answer Correct or Incorrect. Final answer, one word.
wall floor ceiling door window table chair sofa bed cabinet shelf lamp picture curtain
refrigerator counter sink toilet bathtub mirror television plant rug desk pillow box board
The outlined region mostly encloses a chair. The label is not a reasonable label for it.
{"verdict": "Correct"} {"verdict": "Incorrect"} {"reasoning": "...", "answer": "Correct"}
0 1 2 3 4 5 6 7 8 9 10 100 512 1024 yes no is it the a an of in on to and or but not
"""


def build_tokenizer(out):
    from tokenizers import Regex, Tokenizer, decoders, models, pre_tokenizers, trainers

    tok = Tokenizer(models.BPE(unk_token=None, byte_fallback=False))
    tok.pre_tokenizer = pre_tokenizers.Sequence(
        [
            pre_tokenizers.Split(Regex(QWEN_SPLIT), behavior="isolated", invert=False),
            pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=False),
        ]
    )
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=1024,
        min_frequency=1,
        special_tokens=SPECIAL,
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    tok.train_from_iterator([CORPUS] * 4, trainer=trainer)
    tok.add_tokens(ADDED)
    tok.save(os.path.join(out, "tokenizer.json"))
    ids = {t: tok.token_to_id(t) for t in SPECIAL + ADDED}
    config = {
        "tokenizer_class": "Qwen2Tokenizer",
        "model_max_length": 4096,
        "bos_token": None,
        "eos_token": "<|im_end|>",
        "pad_token": "<|endoftext|>",
        "unk_token": None,
        "errors": "replace",
        "clean_up_tokenization_spaces": False,
        "split_special_tokens": False,
        "add_prefix_space": False,
        "image_token": "<|image_pad|>",
        "video_token": "<|video_pad|>",
        "vision_start_token": "<|vision_start|>",
        "vision_end_token": "<|vision_end|>",
        "extra_special_tokens": {
            "image_token": "<|image_pad|>",
            "video_token": "<|video_pad|>",
            "vision_start_token": "<|vision_start|>",
            "vision_end_token": "<|vision_end|>",
        },
    }
    write_json(out, "tokenizer_config.json", config)
    with open(os.path.join(out, "chat_template.jinja"), "w") as f:
        f.write(CHAT_TEMPLATE)
    return tok.get_vocab_size(), ids


def write_json(out, name, value):
    with open(os.path.join(out, name), "w") as f:
        json.dump(value, f, indent=2, sort_keys=True)
        f.write("\n")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)

    import torch
    from transformers import Qwen3VLConfig, Qwen3VLForConditionalGeneration

    vocab, ids = build_tokenizer(a.out)
    vocab = (vocab + 63) // 64 * 64  # padded like Qwen's embedding tables
    head_dim = 64
    config = Qwen3VLConfig(
        text_config={
            "vocab_size": vocab,
            "hidden_size": 64,
            "intermediate_size": 128,
            "num_hidden_layers": 2,
            "num_attention_heads": 4,
            "num_key_value_heads": 2,
            "head_dim": head_dim,
            "max_position_embeddings": 4096,
            "rms_norm_eps": 1e-6,
            "tie_word_embeddings": False,
            "rope_parameters": {
                "rope_type": "default",
                "rope_theta": 5000000.0,
                "mrope_section": [12, 10, 10],  # sums to head_dim / 2
                "mrope_interleaved": True,
            },
            "bos_token_id": ids["<|endoftext|>"],
            "eos_token_id": ids["<|im_end|>"],
            "dtype": "float32",
        },
        vision_config={
            "depth": 2,
            "hidden_size": 64,
            "intermediate_size": 128,
            "num_heads": 4,
            "patch_size": 16,
            "spatial_merge_size": 2,
            "temporal_patch_size": 2,
            "out_hidden_size": 64,
            "num_position_embeddings": 2304,
            "deepstack_visual_indexes": [1],
        },
        image_token_id=ids["<|image_pad|>"],
        video_token_id=ids["<|video_pad|>"],
        vision_start_token_id=ids["<|vision_start|>"],
        vision_end_token_id=ids["<|vision_end|>"],
        tie_word_embeddings=False,
    )
    torch.manual_seed(a.seed)
    model = Qwen3VLForConditionalGeneration(config).to(torch.float32)
    model.save_pretrained(a.out, safe_serialization=True)
    write_json(
        a.out,
        "generation_config.json",
        {"bos_token_id": ids["<|endoftext|>"], "eos_token_id": [ids["<|im_end|>"], ids["<|endoftext|>"]],
         "pad_token_id": ids["<|endoftext|>"], "do_sample": False},
    )
    image = {
        "image_processor_type": "Qwen2VLImageProcessor",
        "processor_class": "Qwen3VLProcessor",
        "do_resize": True,
        "do_rescale": True,
        "do_normalize": True,
        "do_convert_rgb": True,
        "rescale_factor": 1 / 255,
        "image_mean": [0.5, 0.5, 0.5],
        "image_std": [0.5, 0.5, 0.5],
        "patch_size": 16,
        "temporal_patch_size": 2,
        "merge_size": 2,
        # 32×32 pixels per token after the 2×2 merge; at most 256 tokens a crop.
        "size": {"shortest_edge": 32 * 32 * 4, "longest_edge": 32 * 32 * 256},
    }
    write_json(a.out, "preprocessor_config.json", image)
    video = dict(image, video_processor_type="Qwen3VLVideoProcessor", fps=2, min_frames=4, max_frames=8)
    video.pop("image_processor_type")
    write_json(a.out, "video_preprocessor_config.json", video)
    n = sum(p.numel() for p in model.parameters())
    print(f"tiny Qwen3-VL in {a.out}: {n} parameters, vocabulary {vocab}", file=sys.stderr)


if __name__ == "__main__":
    main()
