// SPDX-License-Identifier: MIT
// The minimal tokenizer trainer: procedural zoo clips, a split by character, a few hundred
// steps of the `small` configuration, a validation pass, a checkpoint. Everything the full
// `samor train` adds (real BVH, progress bar, CSV, plots, resume) is built on the same calls.
//
//   samor_train_tokenizer [OUT.safetensors] [STEPS]

#include <cstdio>
#include <cstdlib>
#include <string>

#include <samor/samor.hpp>

int main(int argc, char** argv) try {
  samor::retain_freed_memory();  // large temporaries are reused, not re-faulted each step
  const std::string out = argc > 1 ? argv[1] : "tokenizer.safetensors";
  const long long steps = argc > 2 ? std::atoll(argv[2]) : 300;
  const std::uint64_t seed = 1;

  // 1. Data: zoo clips, 15% of the characters held out for validation, normalization from train.
  auto clips = samor::data::zoo_clips(220, seed);
  auto split = samor::data::split_by_character(clips, 0.15, seed);
  const auto cfg = samor::model::TokenizerConfig::named("small");
  samor::model::TrainingData data;
  data.stats = samor::model::training_stats(cfg, split.train);
  data.train = std::move(split.train);
  data.validation = std::move(split.validation);

  // 2. Model and trainer: K = 8 part tokens, RVQ with one shared codebook set.
  samor::model::TokenizerTrainer trainer(cfg, std::move(data), seed, steps);
  std::printf("%lld parameters, %zu training windows\n",
              static_cast<long long>(samor::nn::parameter_count<float>(trainer.model())), trainer.train_windows());

  // 3. Train: each step samples a batch, runs forward / backward and one Adam update.
  while (trainer.steps() < steps) {
    const auto log = trainer.step();
    if (log.step % 50 == 0 || log.step == 1)
      std::printf("step %5lld  loss %.4f  rec %.4f  att %.3f  perplexity %.1f  %.2f s/step\n", log.step, log.total,
                  log.reconstruction, log.attention, log.perplexity, log.seconds);
  }

  // 4. Validate on characters never seen in training, then save.
  const auto v = trainer.validate();
  std::printf("validation: nMPJPE %.4f (global %.4f) over %lld windows\n", v.nmpjpe, v.nmpjpe_global,
              static_cast<long long>(v.windows));
  trainer.save(out);
  std::printf("wrote %s\n", out.c_str());
  return 0;
} catch (const std::exception& e) {
  std::fprintf(stderr, "samor_train_tokenizer: %s\n", e.what());
  return 1;
}
