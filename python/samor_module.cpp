// SPDX-License-Identifier: MIT
// The `samor` Python module (pybind11) over the library API of include/samor/api/: BVH files,
// skeletons and motion as NumPy arrays, the canonical frame and features, part slots, the zoo,
// the tokenizer (encode, decode on any rig, transfer, compose), the generator (generate, edit),
// tokenizer training with a progress callback, and the viewer page. python/samor/__init__.py
// re-exports it; python/samor/_samor.pyi is its type stub (tests/python checks the two agree).
//
// Arrays: what a Clip, Tokens or a clip's model view holds is returned without a copy (the array
// keeps its owner alive; a Clip's arrays are read-only, since a Clip is immutable); arrays passed
// in are copied. Long calls (reading, encoding, decoding, generating, training) release the GIL.
// samor's exceptions arrive as samor.Error and its subclasses, with the library's messages
// (FILE:LINE for BVH).

#include <pybind11/functional.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>
#include <pybind11/stl/filesystem.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include <samor/api.hpp>
#include <samor/core/version.hpp>
#include <samor/data/training_clips.hpp>
#include <samor/training/tokenizer_trainer.hpp>

namespace py = pybind11;
namespace fs = std::filesystem;
using samor::index_t;

namespace {

// ---------------------------------------------------------------------------------------------
// Arrays
// ---------------------------------------------------------------------------------------------

template <class E>
std::vector<py::ssize_t> c_strides(const E& e, std::size_t item) {
  const std::size_t R = e.size();
  std::vector<py::ssize_t> s(R);
  py::ssize_t at = static_cast<py::ssize_t>(item);
  for (std::size_t i = R; i-- > 0;) {
    s[i] = at;
    at *= static_cast<py::ssize_t>(std::max<index_t>(e[i], 1));
  }
  return s;
}

template <class E>
std::vector<py::ssize_t> shape_of(const E& e) {
  return std::vector<py::ssize_t>(e.begin(), e.end());
}

// A tensor handed to NumPy without a copy: the array owns it.
template <class T, class S>
py::array_t<T> owned_array(samor::Tensor<T, S>&& t) {
  using Owned = samor::Tensor<T, S>;
  auto* heap = new Owned(std::move(t));
  py::capsule owner(heap, [](void* p) { delete static_cast<Owned*>(p); });
  return py::array_t<T>(shape_of(heap->extents()), c_strides(heap->extents(), sizeof(T)), heap->data(), owner);
}

// A view of a tensor `owner` keeps alive; read-only unless `writeable`.
template <class T, class S>
py::array_t<T> view_array(const samor::Tensor<T, S>& t, const py::object& owner, bool writeable = false) {
  py::array_t<T> a(shape_of(t.extents()), c_strides(t.extents(), sizeof(T)), t.data(), owner);
  if (!writeable) a.attr("flags").attr("writeable") = false;
  return a;
}

// A C-ordered copy of a NumPy array of rank R, its shape checked.
template <class T, std::size_t R>
samor::Tensor<T, samor::dynamic_shape<R>> tensor_from(const py::array_t<T, py::array::c_style | py::array::forcecast>& a,
                                                      const char* what) {
  if (a.ndim() != static_cast<py::ssize_t>(R))
    throw samor::shape_error(std::string("samor: ") + what + " must have " + std::to_string(R) + " dimensions, got " +
                             std::to_string(a.ndim()));
  std::array<index_t, R> e{};
  for (std::size_t i = 0; i < R; ++i) e[i] = static_cast<index_t>(a.shape(static_cast<py::ssize_t>(i)));
  samor::Tensor<T, samor::dynamic_shape<R>> t(e);
  if (t.size() > 0) std::memcpy(t.data(), a.data(), static_cast<std::size_t>(t.size()) * sizeof(T));
  return t;
}

// The folder a file is written into, made when missing (as `samor train --out` makes its run).
const fs::path& with_parent(const fs::path& p) {
  if (p.has_parent_path()) fs::create_directories(p.parent_path());
  return p;
}

py::object json_to_python(const std::string& text) { return py::module_::import("json").attr("loads")(text); }
std::string python_to_json(const py::handle& o) { return py::module_::import("json").attr("dumps")(o).cast<std::string>(); }

// ---------------------------------------------------------------------------------------------
// Skeletons
// ---------------------------------------------------------------------------------------------

samor::Channel channel_from(const std::string& s) {
  for (int k = 0; k < 6; ++k)
    if (s == samor::channel_name(static_cast<samor::Channel>(k))) return static_cast<samor::Channel>(k);
  throw samor::error("samor.Skeleton: unknown channel '" + s + "' (expected Xposition, Yposition, Zposition, Xrotation, Yrotation or Zrotation)");
}

samor::Skeleton make_skeleton(std::vector<std::string> names, std::vector<int> parents,
                              const py::array_t<double, py::array::c_style | py::array::forcecast>& offsets,
                              const std::vector<std::vector<std::string>>& channels,
                              const std::vector<std::pair<int, std::array<double, 3>>>& end_sites) {
  samor::Skeleton sk;
  const auto off = tensor_from<double, 2>(offsets, "offsets");
  const index_t J = static_cast<index_t>(names.size());
  if (off.extents()[0] != J || off.extents()[1] != 3)
    throw samor::shape_error("samor.Skeleton: offsets " + samor::shape_string(off.extents()) + " for " + std::to_string(J) +
                             " joints (expected (J, 3))");
  if (static_cast<index_t>(parents.size()) != J || static_cast<index_t>(channels.size()) != J)
    throw samor::shape_error("samor.Skeleton: " + std::to_string(J) + " names, " + std::to_string(parents.size()) + " parents, " +
                             std::to_string(channels.size()) + " channel lists (one each per joint)");
  sk.names = std::move(names);
  sk.parents = std::move(parents);
  for (index_t j = 0; j < J; ++j) sk.offsets.push_back({off(j, 0), off(j, 1), off(j, 2)});
  for (const auto& ch : channels) {
    std::vector<samor::Channel> c;
    for (const auto& s : ch) c.push_back(channel_from(s));
    sk.channels.push_back(std::move(c));
  }
  for (const auto& [parent, o] : end_sites) sk.end_sites.push_back({parent, {o[0], o[1], o[2]}});
  sk.validate();
  return sk;
}

py::array_t<double> offsets_of(const samor::Skeleton& sk) {
  samor::Tensor<double, samor::dynamic_shape<2>> t({sk.joint_count(), 3});
  for (index_t j = 0; j < sk.joint_count(); ++j)
    for (int a = 0; a < 3; ++a) t(j, a) = sk.offsets[static_cast<std::size_t>(j)][static_cast<std::size_t>(a)];
  return owned_array(std::move(t));
}

// ---------------------------------------------------------------------------------------------
// Options from keyword arguments
// ---------------------------------------------------------------------------------------------

samor::model::GenerationOptions generation_options(index_t iterations, double temperature, index_t top_k, double cfg,
                                                   double residual_cfg, std::uint64_t seed, double residual_temperature) {
  samor::model::GenerationOptions o;
  o.iterations = iterations;
  o.temperature = temperature;
  o.residual_temperature = residual_temperature;
  o.top_k = top_k;
  o.cfg_scale = cfg;
  o.residual_cfg_scale = residual_cfg;
  o.seed = seed;
  o.validate();
  return o;
}

// Part slots named ("hind_left") or numbered (0-7).
std::set<index_t> slots_from(const py::iterable& slots) {
  std::set<index_t> out;
  for (const auto& s : slots) {
    if (py::isinstance<py::str>(s)) {
      out.insert(static_cast<index_t>(samor::part_slot_from_name(s.cast<std::string>())));
    } else {
      const auto k = s.cast<index_t>();
      if (k < 0 || k >= samor::part_slot_count)
        throw samor::error("samor: part slot " + std::to_string(k) + " out of range (0-" + std::to_string(samor::part_slot_count - 1) + ")");
      out.insert(k);
    }
  }
  return out;
}

// A configuration from a preset name or a dict of fields (missing ones from the preset its "name"
// field gives, else `fallback`), then `overrides`; unknown fields refused. Config is the tokenizer's
// or the generator's: `named` and `to_json` come from it, `parse` reads the merged JSON.
template <class Config, class Parse>
Config config_from(const py::object& config, const py::object& overrides, const char* what, const char* fallback, Parse parse) {
  if (!py::isinstance<py::str>(config) && !py::isinstance<py::dict>(config))
    throw samor::error(std::string("samor: a ") + what + " configuration is a preset name or a dict of fields");
  std::string name = fallback;
  py::dict fields_in;
  if (py::isinstance<py::str>(config)) {
    name = config.cast<std::string>();
  } else {
    fields_in = py::dict(config);
    if (fields_in.contains("name")) name = py::str(fields_in["name"]).cast<std::string>();
  }
  nlohmann::json j = nlohmann::json::parse(samor::model::to_json(Config::named(name)));
  auto merge = [&](const py::handle& d) {
    const auto fields = nlohmann::json::parse(python_to_json(d));  // named: items() refers into it
    for (const auto& [k, v] : fields.items()) {
      if (!j.contains(k)) throw samor::error(std::string("samor: unknown ") + what + " configuration field '" + k + "'");
      j[k] = v;
    }
  };
  merge(fields_in);
  if (!overrides.is_none()) merge(overrides);
  return parse(j.dump());
}

samor::model::TokenizerConfig tokenizer_config_from(const py::object& config, const py::object& overrides) {
  return config_from<samor::model::TokenizerConfig>(config, overrides, "tokenizer", "small",
                                                    [](const std::string& t) { return samor::model::config_from_json(t); });
}

// ---------------------------------------------------------------------------------------------
// Training
// ---------------------------------------------------------------------------------------------

py::dict step_dict(const samor::model::TokenizerStepLog& s) {
  py::dict d;
  d["step"] = s.step;
  d["lr"] = s.lr;
  d["total"] = s.total;
  d["reconstruction"] = s.reconstruction;
  d["position"] = s.position;
  d["velocity"] = s.velocity;
  d["commitment"] = s.commitment;
  d["attention"] = s.attention;
  d["decoder_attention"] = s.decoder_attention;
  d["trajectory"] = s.trajectory;
  d["grad_norm"] = s.grad_norm;
  d["perplexity"] = s.perplexity;
  d["usage"] = s.usage;
  d["resets"] = s.resets;
  d["active_layers"] = s.active_layers;
  d["seconds"] = s.seconds;
  return d;
}

py::dict validation_dict(const samor::model::TokenizerValidationLog& v) {
  py::dict d;
  d["step"] = v.step;
  d["windows"] = v.windows;
  d["total"] = v.total;
  d["reconstruction"] = v.reconstruction;
  d["nmpjpe"] = v.nmpjpe;
  d["nmpjpe_global"] = v.nmpjpe_global;
  return d;
}

py::dict generator_step_dict(const samor::model::GeneratorStepLog& s) {
  py::dict d;
  d["step"] = s.step;
  d["lr"] = s.lr;
  d["total"] = s.total;
  d["base"] = s.base;
  d["residual"] = s.residual;
  d["contrastive"] = s.contrastive;
  d["base_accuracy"] = s.base_accuracy;
  d["residual_accuracy"] = s.residual_accuracy;
  d["grad_norm"] = s.grad_norm;
  d["seconds"] = s.seconds;
  return d;
}

py::dict generator_validation_dict(const samor::model::GeneratorValidationLog& v) {
  py::dict d;
  d["step"] = v.step;
  d["clips"] = v.clips;
  d["total"] = v.total;
  d["base"] = v.base;
  d["residual"] = v.residual;
  d["base_accuracy"] = v.base_accuracy;
  d["residual_accuracy"] = v.residual_accuracy;
  return d;
}

// Where training clips come from, from the trainers' keyword arguments.
samor::data::ClipSource clip_source(const std::string& data, int zoo_clips, const std::vector<std::string>& bvh,
                                    const std::vector<std::string>& exclude, const std::vector<std::string>& holdout_family,
                                    double validation_fraction, bool lenient, bool zoo_variation) {
  samor::data::ClipSource s;
  s.data = data;
  s.bvh_dirs = bvh;
  s.exclude = exclude;
  s.holdout_family = holdout_family;
  s.zoo_count = zoo_clips;
  s.validation_fraction = validation_fraction;
  s.lenient = lenient;
  if (!zoo_variation) s.zoo_options = {};
  return s;
}

// The loop both trainers' fit() run: steps with the GIL released, progress(dict) every `every`
// steps and after each validation, checkpoints, Ctrl-C (or an exception in progress) between steps.
template <class Trainer, class StepDict, class ValidationDict, class Save>
py::dict fit_loop(const std::string& who, Trainer& t, long long steps, const std::function<void(py::dict)>& progress, long long every,
                  long long validate_every, const std::optional<fs::path>& checkpoint, long long checkpoint_every, StepDict step_dict,
                  ValidationDict validation_dict, Save save) {
  if (steps < t.steps())
    throw samor::error(who + ".fit: steps is the step to train to; the trainer is at step " + std::to_string(t.steps()) + " already");
  if (every < 1) throw samor::error(who + ".fit: every must be >= 1");
  py::dict last;
  while (t.steps() < steps) {
    decltype(t.step()) s;
    {
      py::gil_scoped_release nogil;
      s = t.step();
    }
    if (!std::isfinite(s.total))
      throw samor::error(who + ".fit: the loss became " + std::to_string(s.total) + " at step " + std::to_string(s.step));
    last = step_dict(s);
    if (validate_every > 0 && s.step % validate_every == 0) {
      decltype(t.validate()) v;
      {
        py::gil_scoped_release nogil;
        v = t.validate();
      }
      last["validation"] = validation_dict(v);
    }
    if (checkpoint && checkpoint_every > 0 && s.step % checkpoint_every == 0) {
      py::gil_scoped_release nogil;
      save(with_parent(*checkpoint));
    }
    if (progress && (s.step % every == 0 || s.step == steps || last.contains("validation"))) progress(last);
    if (PyErr_CheckSignals() != 0) throw py::error_already_set();  // Ctrl-C stops between steps
  }
  if (checkpoint) {
    py::gil_scoped_release nogil;
    save(with_parent(*checkpoint));
  }
  return last;
}

// The tokenizer trainer with the clips it reads (the zoo and BVH folders, split by character).
class PyTokenizerTrainer {
 public:
  PyTokenizerTrainer(const samor::model::TokenizerConfig& cfg, const samor::data::ClipSource& source, std::uint64_t seed,
                     long long steps) {
    auto clips = samor::data::load_training_clips(source, seed, static_cast<double>(cfg.fps), "samor.TokenizerTrainer");
    samor::model::TrainingData td;
    td.train = std::move(clips.train);
    td.validation = std::move(clips.validation);
    td.stats = samor::model::training_stats(cfg, td.train);
    validation_characters_ = clips.validation_characters;
    trainer_ = std::make_unique<samor::model::TokenizerTrainer>(cfg, std::move(td), seed, steps);
  }
  samor::model::TokenizerTrainer& get() { return *trainer_; }
  std::size_t validation_characters() const { return validation_characters_; }

  // A Tokenizer holding a copy of the weights as they are now.
  samor::Tokenizer snapshot() {
    auto& src = trainer_->model();
    auto m = std::make_unique<samor::model::PartTokenizer<float>>(trainer_->config(), 1);
    copy_refs(samor::nn::parameters<float>(src), samor::nn::parameters<float>(*m));
    copy_refs(samor::nn::buffers<float>(src), samor::nn::buffers<float>(*m));
    return samor::Tokenizer(std::move(m), trainer_->data().stats);
  }

 private:
  static void copy_refs(const std::vector<samor::nn::ParamRef<float>>& from, const std::vector<samor::nn::ParamRef<float>>& to) {
    if (from.size() != to.size()) throw samor::assertion_error("samor.TokenizerTrainer.tokenizer: parameter lists differ");
    for (std::size_t i = 0; i < from.size(); ++i) {
      if (from[i].name != to[i].name || from[i].size != to[i].size)
        throw samor::assertion_error("samor.TokenizerTrainer.tokenizer: parameter " + from[i].name + " differs");
      std::copy(from[i].value, from[i].value + from[i].size, to[i].value);
    }
  }
  std::unique_ptr<samor::model::TokenizerTrainer> trainer_;
  std::size_t validation_characters_ = 0;
};

// The generator trainer on the codes a tokenizer file gives of the clips it reads.
class PyGeneratorTrainer {
 public:
  PyGeneratorTrainer(const fs::path& tokenizer, samor::model::GeneratorConfig cfg, const samor::data::ClipSource& source,
                     std::uint64_t seed, long long steps, const std::optional<fs::path>& text_table) {
    tokenizer_ = fs::absolute(tokenizer.empty() ? samor::shipped_model_file("tokenizer.safetensors")
                                                : samor::model_file_of(tokenizer, "tokenizer.safetensors"));
    auto loaded = samor::model::load_tokenizer(tokenizer_);
    cfg.adopt(loaded.model->config());
    samor::model::GeneratorData gd;
    if (text_table) {
      gd.text = samor::model::TextEmbeddingTable::load(*text_table);
      cfg.text_dim = gd.text.width();
    }
    cfg.validate();
    auto clips = samor::data::load_training_clips(source, seed, static_cast<double>(loaded.model->config().fps), "samor.GeneratorTrainer");
    samor::model::ClipCodec<float> codec(*loaded.model, loaded.stats);
    gd.train = samor::model::encode_clips(codec, clips.train);
    gd.validation = samor::model::encode_clips(codec, clips.validation);
    if (!cfg.builtin_text())
      for (const auto* set : {&gd.train, &gd.validation})
        for (const auto& cc : *set)
          if (!gd.text.contains(cc.caption))
            throw samor::error("samor.GeneratorTrainer: " + text_table->string() + " has no vector for the caption '" + cc.caption + "' (" +
                               cc.source + ")");
    trainer_ = std::make_unique<samor::model::GeneratorTrainer>(cfg, std::move(gd), seed, steps);
    metadata_ = {{"generator.tokenizer", tokenizer_.string()}, {"generator.tokenizer_id", samor::model::tokenizer_identity(tokenizer_)}};
    if (text_table) metadata_["generator.text_table"] = fs::absolute(*text_table).string();
  }
  samor::model::GeneratorTrainer& get() { return *trainer_; }
  const fs::path& tokenizer() const { return tokenizer_; }
  // What a checkpoint records beside the weights: the tokenizer (path and identity), the text table.
  const std::map<std::string, std::string>& metadata() const { return metadata_; }

 private:
  std::unique_ptr<samor::model::GeneratorTrainer> trainer_;
  fs::path tokenizer_;
  std::map<std::string, std::string> metadata_;
};

}  // namespace

PYBIND11_MODULE(_samor, m) {
  m.doc() =
      "samor: motion of articulated characters of any skeleton as K part tokens per time step.\n\n"
      "Read BVH files (read_clip, read_rig), encode them with a trained Tokenizer, decode the tokens on any\n"
      "rig (transfer), compose parts of two clips, generate motion from text with a Generator and edit\n"
      "parts of it, train a tokenizer (TokenizerTrainer), write BVH files and viewer pages.";

  // Exceptions: samor.Error and one subclass per kind, with the library's messages.
  static py::exception<samor::error> error_type(m, "Error", PyExc_RuntimeError);
  static py::exception<samor::parse_error> parse_type(m, "ParseError", error_type.ptr());
  static py::exception<samor::io_error> io_type(m, "IoError", error_type.ptr());
  static py::exception<samor::shape_error> shape_type(m, "ShapeError", error_type.ptr());
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const samor::parse_error& e) {
      parse_type(e.what());
    } catch (const samor::io_error& e) {
      io_type(e.what());
    } catch (const samor::shape_error& e) {
      shape_type(e.what());
    } catch (const samor::error& e) {
      error_type(e.what());
    }
  });

  m.attr("__version__") = samor::version_string();
  m.attr("feature_dim") = samor::feature_dim;
  {
    py::list slots;
    for (int i = 0; i < samor::part_slot_count; ++i) slots.append(samor::part_slot_name(static_cast<samor::PartSlot>(i)));
    m.attr("part_slots") = slots;
  }
  m.def("set_num_threads", &samor::set_num_threads, py::arg("threads"),
        "Threads samor's own pool runs each call on (default: the machine's cores).");
  m.def("num_threads", &samor::num_threads, "Threads samor's pool runs on.");
  m.def(
      "set_matmul_precision", [](const std::string& p) { samor::set_matmul_precision(samor::parse_matmul_precision(p)); },
      py::arg("precision"),
      "'fp32' (the default) or 'bf16': matrix products with bfloat16 inputs and float sums, through AVX512-BF16 where\n"
      "the CPU has it (fp32 elsewhere; see bf16_matmul_supported), process-wide.");
  m.def(
      "matmul_precision", [] { return std::string(samor::to_string(samor::matmul_precision())); },
      "The matrix products' precision asked for: 'fp32' or 'bf16'.");
  m.def("bf16_matmul_supported", &samor::bf16_matmul_supported, "Whether bf16 products run here (AVX512-BF16).");

  // --- Skeleton ------------------------------------------------------------------------------
  py::class_<samor::Skeleton>(m, "Skeleton",
                              "A joint tree: names, parents (-1 for a root; parents[j] < j), rest offsets from the parent\n"
                              "(file units), the BVH channels of each joint and the End Sites.")
      .def(py::init(&make_skeleton), py::arg("names"), py::arg("parents"), py::arg("offsets"), py::arg("channels"),
           py::arg("end_sites") = std::vector<std::pair<int, std::array<double, 3>>>{},
           "names: J str; parents: J int; offsets: (J, 3); channels: J lists of 'Xposition' ... 'Zrotation';\n"
           "end_sites: (parent, (x, y, z)) pairs. Raises samor.Error when the tree is not valid.")
      .def_property_readonly("names", [](const samor::Skeleton& s) { return s.names; })
      .def_property_readonly("parents", [](const samor::Skeleton& s) { return s.parents; })
      .def_property_readonly("offsets", &offsets_of, "(J, 3) float64, file units")
      .def_property_readonly("channels",
                             [](const samor::Skeleton& s) {
                               std::vector<std::vector<std::string>> out;
                               for (const auto& ch : s.channels) {
                                 std::vector<std::string> c;
                                 for (auto k : ch) c.emplace_back(samor::channel_name(k));
                                 out.push_back(std::move(c));
                               }
                               return out;
                             })
      .def_property_readonly("end_sites",
                             [](const samor::Skeleton& s) {
                               std::vector<std::pair<int, std::array<double, 3>>> out;
                               for (const auto& e : s.end_sites) out.push_back({e.parent, {e.offset[0], e.offset[1], e.offset[2]}});
                               return out;
                             })
      .def_property_readonly("joints", &samor::Skeleton::joint_count)
      .def_property_readonly("channel_count", &samor::Skeleton::channel_count, "channels per frame of motion")
      .def(
          "index",
          [](const samor::Skeleton& s, const std::string& name) {
            for (std::size_t j = 0; j < s.names.size(); ++j)
              if (s.names[j] == name) return static_cast<int>(j);
            throw py::key_error("samor.Skeleton: no joint named '" + name + "'");
          },
          py::arg("name"), "The index of the joint called `name`.")
      .def("rest_positions", [](const samor::Skeleton& s) { return owned_array(samor::rest_positions(s)); },
           "(J, 3) float64: world positions of the joints with no rotation (file units)")
      .def("__len__", &samor::Skeleton::joint_count)
      .def("__repr__", [](const samor::Skeleton& s) {
        return "<samor.Skeleton of " + std::to_string(s.joint_count()) + " joints, root '" + (s.names.empty() ? "" : s.names[0]) + "'>";
      });

  // --- Clip ----------------------------------------------------------------------------------
  py::class_<samor::Clip>(m, "Clip",
                          "A motion clip: a skeleton and its motion in file units at the file's frame rate, immutable.\n"
                          "Its model view (canonical frame, features, part slots) is made on demand at a model's frame\n"
                          "rate (fps=20 by default, the shipped model's) and kept.")
      .def(py::init([](const samor::Skeleton& skeleton, const py::array_t<double, py::array::c_style | py::array::forcecast>& motion,
                       double frame_time, std::string source, std::string caption) {
             samor::Motion mo;
             mo.frame_time = frame_time;
             mo.data = tensor_from<double, 2>(motion, "motion");
             return samor::Clip(skeleton, std::move(mo), std::move(source), std::move(caption));
           }),
           py::arg("skeleton"), py::arg("motion"), py::arg("frame_time"), py::arg("source") = "", py::arg("caption") = "",
           "motion: (frames, skeleton.channel_count) channel values in BVH order (degrees, file units); frame_time in seconds.")
      .def_property_readonly("skeleton", &samor::Clip::skeleton)
      .def_property_readonly(
          "motion", [](const py::object& self) { return view_array(self.cast<const samor::Clip&>().motion().data, self); },
          "(frames, channels) float64, read-only: the channel values as in the file")
      .def_property_readonly("frame_time", [](const samor::Clip& c) { return c.motion().frame_time; })
      .def_property_readonly("fps", &samor::Clip::fps)
      .def_property_readonly("frames", &samor::Clip::frames)
      .def_property_readonly("joints", &samor::Clip::joints)
      .def_property_readonly("seconds", &samor::Clip::seconds)
      .def_property_readonly("source", &samor::Clip::source)
      .def_property_readonly("caption", &samor::Clip::caption)
      .def_property_readonly("warnings", &samor::Clip::warnings, "what a lenient read let through")
      .def(
          "positions",
          [](const samor::Clip& c) {
            samor::Tensor<double, samor::dynamic_shape<3>> p;
            {
              py::gil_scoped_release nogil;
              p = c.positions();
            }
            return owned_array(std::move(p));
          },
          "(frames, J, 3) float64: world positions of the joints (forward kinematics, file units)")
      .def(
          "features",
          [](const py::object& self, double fps) {
            const auto& c = self.cast<const samor::Clip&>();
            const samor::data::MotionClip* mc = nullptr;
            {
              py::gil_scoped_release nogil;
              mc = &c.at(fps);
            }
            return view_array(mc->features, self);
          },
          py::arg("fps") = 20.0,
          "(T, J, 13) float32, read-only: the model's per-joint features at `fps` in the canonical frame (Y up,\n"
          "extent 1, facing +Z at frame 0): root-relative position (3), 6D local rotation (6), velocity (3),\n"
          "foot contact (1); the root's row holds facing change, height, 0, 6D rotation, velocity, contact.")
      .def(
          "canonical_positions",
          [](const samor::Clip& c, double fps) {
            samor::Tensor<double, samor::dynamic_shape<3>> p;
            {
              py::gil_scoped_release nogil;
              p = samor::decode_features(c.at(fps).features).positions;
            }
            return owned_array(std::move(p));
          },
          py::arg("fps") = 20.0, "(T, J, 3) float64: joint positions in the canonical frame at `fps` (decoded from the features)")
      .def(
          "canonical_frame",
          [](const samor::Clip& c, double fps) {
            const auto& f = c.at(fps).frame;
            py::dict d;
            d["up_axis"] = f.up_axis == 2 ? "Z" : "Y";
            d["scale"] = f.scale;
            d["origin"] = std::vector<double>{f.origin[0], f.origin[1], f.origin[2]};
            d["yaw"] = f.yaw;
            d["fps"] = f.fps;
            std::vector<std::vector<double>> rs;
            for (const auto& row : f.root_standing) rs.emplace_back(row.begin(), row.end());
            d["root_standing"] = rs;
            return d;
          },
          py::arg("fps") = 20.0,
          "How the file was brought into the canonical frame: its up axis, scale (1 / rest extent), origin, the\n"
          "yaw turned so that frame 0 faces +Z, the frame rate, and root_standing (3x3 rows): the root's rotation\n"
          "relative to its facing when the rig stands, which the features' root rotation is relative to.")
      .def(
          "part_slots",
          [](const samor::Clip& c, double fps) {
            std::vector<std::string> out;
            for (auto s : c.at(fps).slots.hard) out.emplace_back(samor::part_slot_name(s));
            return out;
          },
          py::arg("fps") = 20.0, "The part slot of each joint ('root', 'spine', 'head', 'tail', 'front_left', ...).")
      .def(
          "part_labels", [](const py::object& self, double fps) { return view_array(self.cast<const samor::Clip&>().at(fps).slots.labels, self); },
          py::arg("fps") = 20.0, "(J, 8) float32, read-only: soft slot labels (rows sum to 1), in the order of samor.part_slots")
      .def(
          "slots_decided_by",
          [](const samor::Clip& c, double fps) {
            std::vector<std::string> out;
            for (bool b : c.at(fps).slots.by_name) out.emplace_back(b ? "name" : "geometry");
            return out;
          },
          py::arg("fps") = 20.0, "Per joint, whether its name or the geometry decided its slot.")
      .def_property_readonly(
          "character", [](const samor::Clip& c) { return c.at(20.0).character; },
          "The character id (16 hex digits from the skeleton): clips of one rig share it.")
      .def("__repr__", [](const samor::Clip& c) {
        char b[160];
        std::snprintf(b, sizeof b, "<samor.Clip '%s': %lld joints, %lld frames at %.4g fps>", c.name().c_str(),
                      static_cast<long long>(c.joints()), static_cast<long long>(c.frames()), c.fps());
        return std::string(b);
      });

  m.def(
      "read_clip",
      [](const fs::path& path, bool lenient) {
        samor::ReadOptions o;
        o.lenient = lenient;
        py::gil_scoped_release nogil;
        return samor::read_clip(path, o);
      },
      py::arg("path"), py::arg("lenient") = false,
      "Reads a BVH file. Strict by default: a file that disagrees with itself raises samor.ParseError naming\n"
      "FILE:LINE; lenient=True reads what can be read and lists the oddities in Clip.warnings.");
  m.def(
      "write_bvh",
      [](const fs::path& path, const samor::Clip& clip, int precision) {
        py::gil_scoped_release nogil;
        samor::write_bvh(path, clip, precision);
      },
      py::arg("path"), py::arg("clip"), py::arg("precision") = 9,
      "Writes the clip as BVH, atomically (the old file or the new one, never half of it).");

  // --- Rig -----------------------------------------------------------------------------------
  py::class_<samor::Rig>(m, "Rig",
                         "A skeleton that receives motion (a decoding target): a clip's skeleton with its frames (they fix\n"
                         "its up axis and scale), or a skeleton alone in its rest pose. Wherever a Rig is asked for, a Clip\n"
                         "or a Skeleton does too.")
      .def(py::init<samor::Clip>(), py::arg("clip"))
      .def(py::init([](const samor::Skeleton& s) { return samor::Rig(s); }), py::arg("skeleton"))
      .def_property_readonly("skeleton", &samor::Rig::skeleton)
      .def_property_readonly("clip", &samor::Rig::clip)
      .def_property_readonly("joints", &samor::Rig::joints)
      .def("__repr__", [](const samor::Rig& r) { return "<samor.Rig of " + std::to_string(r.joints()) + " joints>"; });
  py::implicitly_convertible<samor::Clip, samor::Rig>();
  py::implicitly_convertible<samor::Skeleton, samor::Rig>();
  m.def(
      "read_rig",
      [](const fs::path& path, bool lenient) {
        samor::ReadOptions o;
        o.lenient = lenient;
        py::gil_scoped_release nogil;
        return samor::read_rig(path, o);
      },
      py::arg("path"), py::arg("lenient") = false, "Reads a BVH file as a rig (its skeleton and its frames).");

  // --- The zoo -------------------------------------------------------------------------------
  m.def(
      "zoo",
      [](int count, std::uint64_t seed, const std::optional<std::vector<std::string>>& families, double pace, double tremor,
         double wander, double flat_bind) {
        if (count < 0) throw samor::error("samor.zoo: count must be >= 0");
        std::set<std::string> keep;
        if (families)
          for (const auto& f : *families) {
            bool known = false;
            for (auto fam : samor::zoo::all_families) known = known || f == samor::zoo::family_name(fam);
            if (!known) throw samor::error("samor.zoo: unknown family '" + f + "'");
            keep.insert(f);
          }
        samor::zoo::ZooOptions o;
        o.pace_variation = pace;
        o.tremor = tremor;
        o.heading_wander = wander;
        o.flat_bind_pose = flat_bind;
        std::vector<samor::Clip> out;
        py::gil_scoped_release nogil;
        const auto zc = samor::zoo::make_zoo(count, seed, o);
        for (std::size_t i = 0; i < zc.size(); ++i) {
          const auto& c = zc[i];
          if (!keep.empty() && !keep.count(samor::zoo::family_name(c.character.family))) continue;
          out.emplace_back(c.character.skeleton, c.motion, samor::data::zoo_source(seed, static_cast<int>(i), c), c.caption);
        }
        return out;
      },
      py::arg("count"), py::arg("seed") = 1, py::arg("families") = py::none(), py::arg("pace") = 0.0, py::arg("tremor") = 0.0,
      py::arg("wander") = 0.0, py::arg("flat_bind") = 0.0,
      "`count` clips of the procedural zoo (characters of every family, with captions), the same for the same\n"
      "seed; families: keep only the clips of these (of the `count`). pace, tremor (degrees), wander (rad/s) and\n"
      "flat_bind (a share of rigs) vary them as `samor zoo --zoo-pace ...` does.");
  m.def(
      "zoo_families",
      [] {
        std::vector<std::string> out;
        for (auto f : samor::zoo::all_families) out.emplace_back(samor::zoo::family_name(f));
        return out;
      },
      "The zoo's families ('biped', 'quadruped', ...).");

  // --- Tokens --------------------------------------------------------------------------------
  py::class_<samor::Tokens>(m, "Tokens",
                            "A clip's tokens: codes (S, K, Q) int64, K part tokens of Q residual layers per step of the\n"
                            "tokenizer's `downsample` frames, and what decoding them needs.")
      .def(py::init([](const py::array_t<std::int64_t, py::array::c_style | py::array::forcecast>& codes, index_t frames, double fps,
                       std::string caption) {
             samor::Tokens t;
             t.codes = tensor_from<std::int64_t, 3>(codes, "codes");
             t.frames = frames;
             t.fps = fps;
             t.caption = std::move(caption);
             return t;
           }),
           py::arg("codes"), py::arg("frames"), py::arg("fps"), py::arg("caption") = "")
      .def_property(
          "codes", [](const py::object& self) { return view_array(self.cast<const samor::Tokens&>().codes, self, true); },
          [](samor::Tokens& t, const py::array_t<std::int64_t, py::array::c_style | py::array::forcecast>& codes) {
            t.codes = tensor_from<std::int64_t, 3>(codes, "codes");
          },
          "(S, K, Q) int64, writeable in place")
      .def_readwrite("frames", &samor::Tokens::frames, "frames they stand for at `fps`")
      .def_readwrite("fps", &samor::Tokens::fps)
      .def_readwrite("caption", &samor::Tokens::caption)
      .def_readwrite("floor_height", &samor::Tokens::floor_height,
                     "how high above its floor the encoded clip's lowest joint was in its median frame (None: tokens from no clip)")
      .def_property_readonly("steps", &samor::Tokens::steps)
      .def_property_readonly("tokens", &samor::Tokens::tokens)
      .def_property_readonly("layers", &samor::Tokens::layers)
      .def_property_readonly("seconds", &samor::Tokens::seconds)
      .def("__repr__", [](const samor::Tokens& t) {
        return "<samor.Tokens " + samor::shape_string(t.codes.extents()) + " for " + std::to_string(t.frames) + " frames>";
      });

  // --- Tokenizer -----------------------------------------------------------------------------
  py::class_<samor::Tokenizer>(m, "Tokenizer", "A trained part tokenizer with its normalization.")
      .def_static(
          "load",
          [](const std::optional<fs::path>& path) {
            py::gil_scoped_release nogil;
            return samor::Tokenizer::load(path.value_or(fs::path{}));
          },
          py::arg("path") = py::none(),
          "Loads a checkpoint, a training run directory or a model folder; None loads the shipped model\n"
          "($SAMOR_MODEL_DIR, or the one installed with this module).")
      .def_property_readonly("config", [](const samor::Tokenizer& t) { return json_to_python(samor::model::to_json(t.config())); })
      .def_property_readonly("fps", &samor::Tokenizer::fps)
      .def_property_readonly("downsample", &samor::Tokenizer::downsample, "frames per token step")
      .def_property_readonly("parts", &samor::Tokenizer::parts, "part tokens per step")
      .def_property_readonly("file", [](const samor::Tokenizer& t) { return t.file().string(); })
      .def("encode", &samor::Tokenizer::encode, py::arg("clip"), py::call_guard<py::gil_scoped_release>(),
           "The clip's tokens over all its frames.")
      .def(
          "decode",
          [](samor::Tokenizer& t, const samor::Tokens& tokens, const samor::Rig& rig, bool use_rotations, bool ground,
             double limb_clearance, bool plant_feet, bool rig_bone_lengths) {
            samor::DecodeOptions o;
            o.ik.use_rotations = use_rotations;
            o.ground = ground;
            o.limb_clearance = limb_clearance;
            o.plant_feet = plant_feet;
            o.rig_bone_lengths = rig_bone_lengths;
            py::gil_scoped_release nogil;
            return t.decode(tokens, rig, o);
          },
          py::arg("tokens"), py::arg("rig"), py::arg("use_rotations") = false, py::arg("ground") = true,
          py::arg("limb_clearance") = samor::LimbClearanceOptions{}.clearance, py::arg("plant_feet") = true,
          py::arg("rig_bone_lengths") = true,
          "The tokens as motion of the rig's skeleton (IK from the decoded positions; use_rotations=True also\n"
          "reads the decoded rotations), at the tokenizer's frame rate; ground=True shifts the clip vertically so\n"
          "that the joints decoded in contact stand on the rig's floor; bones that stand apart are kept at least\n"
          "limb_clearance apart (normalized units; 0: as decoded); plant_feet=True (with ground) holds a foot\n"
          "decoded in contact still on the floor and keeps the legs' joints above it; rig_bone_lengths=True writes\n"
          "the rig's own bone lengths where its joints have position channels (False: the decoded ones).")
      .def(
          "decode_features",
          [](samor::Tokenizer& t, const samor::Tokens& tokens, const samor::Rig& rig) {
            samor::Tensor<float, samor::dynamic_shape<3>> f;
            {
              py::gil_scoped_release nogil;
              f = t.decode_features(tokens, rig);
            }
            return owned_array(std::move(f));
          },
          py::arg("tokens"), py::arg("rig"), "(frames, J, 13) float32: the decoded features on the rig (canonical frame)")
      .def(
          "reconstruct",
          [](samor::Tokenizer& t, const samor::Clip& c) {
            py::gil_scoped_release nogil;
            return t.reconstruct(c);
          },
          py::arg("clip"), "The clip encoded and decoded on its own skeleton.")
      .def(
          "transfer",
          [](samor::Tokenizer& t, const samor::Clip& c, const samor::Rig& rig) {
            py::gil_scoped_release nogil;
            return t.transfer(c, rig);
          },
          py::arg("clip"), py::arg("rig"), "The clip's motion on another skeleton (cross-topology transfer).")
      .def(
          "compose",
          [](const samor::Tokenizer& t, const samor::Tokens& a, const samor::Tokens& b, const py::iterable& from_a) {
            return t.compose(a, b, slots_from(from_a));
          },
          py::arg("a"), py::arg("b"), py::arg("from_a"),
          "Tokens whose part slots `from_a` (names such as 'hind_left', or numbers) come from a, the others from b.")
      .def("__repr__", [](const samor::Tokenizer& t) {
        return "<samor.Tokenizer '" + t.config().name + "' K " + std::to_string(t.parts()) + ", " + t.file().string() + ">";
      });

  // --- Generator -----------------------------------------------------------------------------
  py::class_<samor::EditResult>(m, "EditResult", "What Generator.edit regenerated.")
      .def_readonly("tokens", &samor::EditResult::tokens)
      .def_property_readonly(
          "mask", [](const py::object& self) { return view_array(self.cast<const samor::EditResult&>().mask, self); },
          "(S, K) uint8: 1 where tokens were regenerated")
      .def_readonly("first_step", &samor::EditResult::first_step)
      .def_readonly("end_step", &samor::EditResult::end_step);

  py::class_<samor::Generator>(m, "Generator", "A trained MaskGIT generator with the tokenizer whose codes it generates.")
      .def_static(
          "load",
          [](const std::optional<fs::path>& path, const std::optional<fs::path>& tokenizer, const std::optional<fs::path>& text_table) {
            samor::GeneratorFiles f;
            if (tokenizer) f.tokenizer = *tokenizer;
            if (text_table) f.text_table = *text_table;
            py::gil_scoped_release nogil;
            return samor::Generator::load(path.value_or(fs::path{}), f);
          },
          py::arg("path") = py::none(), py::arg("tokenizer") = py::none(), py::arg("text_table") = py::none(),
          "Loads a generator (checkpoint, run directory or model folder; None: the shipped model) and the tokenizer\n"
          "it records; a tokenizer it was not trained on is refused.")
      .def_property_readonly("tokenizer", &samor::Generator::tokenizer, py::return_value_policy::reference_internal)
      .def_property_readonly("config", [](const samor::Generator& g) { return json_to_python(samor::model::to_json(g.config())); })
      .def(
          "generate",
          [](samor::Generator& g, const std::string& text, const samor::Rig& rig, double seconds, index_t iterations, double temperature,
             index_t top_k, double cfg, double residual_cfg, std::uint64_t seed, double residual_temperature) {
            const auto o = generation_options(iterations, temperature, top_k, cfg, residual_cfg, seed, residual_temperature);
            py::gil_scoped_release nogil;
            return g.generate(text, rig, seconds, o);
          },
          py::arg("text"), py::arg("rig"), py::arg("seconds") = 4.0, py::arg("iterations") = 10, py::arg("temperature") = 1.0,
          py::arg("top_k") = 0, py::arg("cfg") = 4.0, py::arg("residual_cfg") = 5.0, py::arg("seed") = 1,
          py::arg("residual_temperature") = 1.0,
          "Tokens of `seconds` of motion for `text` on `rig` (decode them with .tokenizer.decode).")
      .def(
          "edit",
          [](samor::Generator& g, const samor::Tokens& tokens, const samor::Rig& rig, const std::string& text, const py::iterable& parts,
             double start, double end, index_t iterations, double temperature, index_t top_k, double cfg, double residual_cfg,
             std::uint64_t seed, double residual_temperature) {
            const auto o = generation_options(iterations, temperature, top_k, cfg, residual_cfg, seed, residual_temperature);
            const auto slots = slots_from(parts);
            py::gil_scoped_release nogil;
            return g.edit(tokens, rig, text, slots, start, end, o);
          },
          py::arg("tokens"), py::arg("rig"), py::arg("text"), py::arg("parts"), py::arg("start") = 0.0, py::arg("end") = -1.0,
          py::arg("iterations") = 10, py::arg("temperature") = 1.0, py::arg("top_k") = 0, py::arg("cfg") = 4.0,
          py::arg("residual_cfg") = 5.0, py::arg("seed") = 1, py::arg("residual_temperature") = 1.0,
          "Regenerates the tokens of the part slots `parts` over the seconds [start, end) (end < 0: to the end)\n"
          "for `text`; every other token stays as it was.");

  // --- Training ------------------------------------------------------------------------------
  py::class_<PyTokenizerTrainer>(m, "TokenizerTrainer",
                                 "Trains a part tokenizer on the procedural zoo and BVH folders, as `samor train` does.")
      .def(py::init([](const py::object& config, const py::object& overrides, const std::string& data, int zoo_clips,
                       const std::vector<std::string>& bvh, const std::vector<std::string>& exclude,
                       const std::vector<std::string>& holdout_family, double validation_fraction, bool lenient, bool zoo_variation,
                       std::uint64_t seed, long long steps) {
             const auto cfg = tokenizer_config_from(config, overrides);
             if (steps < 0) throw samor::error("samor.TokenizerTrainer: steps must be >= 0 (0: no planned length)");
             const auto s = clip_source(data, zoo_clips, bvh, exclude, holdout_family, validation_fraction, lenient, zoo_variation);
             py::gil_scoped_release nogil;
             return std::make_unique<PyTokenizerTrainer>(cfg, s, seed, steps);
           }),
           py::arg("config") = "small", py::arg("overrides") = py::none(), py::arg("data") = "zoo", py::arg("zoo_clips") = 440,
           py::arg("bvh") = std::vector<std::string>{}, py::arg("exclude") = std::vector<std::string>{},
           py::arg("holdout_family") = std::vector<std::string>{}, py::arg("validation_fraction") = 0.1, py::arg("lenient") = false,
           py::arg("zoo_variation") = true, py::arg("seed") = 1, py::arg("steps") = 0,
           "config: a preset name or a dict of fields; overrides: fields to change (e.g. {'batch': 8}).\n"
           "data: 'zoo' or 'none' (only the bvh folders); zoo_variation: the varied zoo training reads by default.\n"
           "steps: the planned length (the learning rate's cosine decays over it; 0: constant after warm-up).")
      .def_property_readonly("config", [](PyTokenizerTrainer& t) { return json_to_python(samor::model::to_json(t.get().config())); })
      .def_property_readonly("steps", [](PyTokenizerTrainer& t) { return t.get().steps(); }, "steps trained so far")
      .def_property_readonly("train_windows", [](PyTokenizerTrainer& t) { return t.get().train_windows(); })
      .def_property_readonly("validation_windows", [](PyTokenizerTrainer& t) { return t.get().validation_windows(); })
      .def_property_readonly("train_clips", [](PyTokenizerTrainer& t) { return t.get().data().train.size(); })
      .def_property_readonly("validation_clips", [](PyTokenizerTrainer& t) { return t.get().data().validation.size(); })
      .def_property_readonly("validation_characters", &PyTokenizerTrainer::validation_characters)
      .def_property(
          "padding_groups", [](PyTokenizerTrainer& t) { return t.get().model().padding_groups(); },
          [](PyTokenizerTrainer& t, samor::index_t groups) { t.get().model().set_padding_groups(groups); },
          "how many runs of rigs of about one size each batch is encoded and decoded in (4; 1: one padded batch). "
          "The same batch and gradients up to float rounding, fewer padded rows.")
      .def(
          "step",
          [](PyTokenizerTrainer& t) {
            samor::model::TokenizerStepLog s;
            {
              py::gil_scoped_release nogil;
              s = t.get().step();
            }
            return step_dict(s);
          },
          "One optimization step on a random batch; its losses and statistics as a dict.")
      .def(
          "validate",
          [](PyTokenizerTrainer& t, std::size_t max_windows) {
            samor::model::TokenizerValidationLog v;
            {
              py::gil_scoped_release nogil;
              v = t.get().validate(max_windows);
            }
            return validation_dict(v);
          },
          py::arg("max_windows") = 64, "Validation on the held-out characters: losses and nMPJPE as a dict.")
      .def(
          "fit",
          [](PyTokenizerTrainer& t, long long steps, const std::function<void(py::dict)>& progress, long long every,
             long long validate_every, const std::optional<fs::path>& checkpoint, long long checkpoint_every) {
            return fit_loop("samor.TokenizerTrainer", t.get(), steps, progress, every, validate_every, checkpoint, checkpoint_every,
                            step_dict, [](const auto& v) { return validation_dict(v); },
                            [&](const fs::path& p) { t.get().save(p); });
          },
          py::arg("steps"), py::arg("progress") = nullptr, py::arg("every") = 10, py::arg("validate_every") = 0,
          py::arg("checkpoint") = py::none(), py::arg("checkpoint_every") = 0,
          "Trains until `steps` steps are done, calling progress(dict) every `every` steps (and after each\n"
          "validation, every `validate_every` steps, under the key 'validation'); with `checkpoint` saves there every\n"
          "`checkpoint_every` steps and at the end. Ctrl-C or an exception in progress stops it between steps.\n"
          "Returns the last step's dict.")
      .def(
          "save", [](PyTokenizerTrainer& t, const fs::path& p) {
            py::gil_scoped_release nogil;
            t.get().save(with_parent(p));
          },
          py::arg("path"), "A checkpoint that resume() continues from exactly (Tokenizer.load reads it too); its folder is made.")
      .def(
          "resume", [](PyTokenizerTrainer& t, const fs::path& p) {
            py::gil_scoped_release nogil;
            t.get().resume(p);
          },
          py::arg("path"), "Continues from a checkpoint of the same configuration and data.")
      .def(
          "initialize_from",
          [](PyTokenizerTrainer& t, const fs::path& p) {
            py::gil_scoped_release nogil;
            t.get().initialize_from(samor::model_file_of(p));
          },
          py::arg("model"),
          "Fine-tuning, before the first step: the weights, codebooks and normalization of a trained tokenizer (a\n"
          "run directory, checkpoint or exported model of the same architecture), with a fresh optimizer and this\n"
          "trainer's schedule and losses. A later resume() of its checkpoints continues exactly.")
      .def(
          "export",
          [](PyTokenizerTrainer& t, const fs::path& p) {
            py::gil_scoped_release nogil;
            samor::model::save_tokenizer(with_parent(p), t.get().model(), t.get().data().stats, t.get().steps());
          },
          py::arg("path"), "The weights as a model ships (no optimizer state): Tokenizer.load reads it.")
      .def("tokenizer", &PyTokenizerTrainer::snapshot, "A Tokenizer holding a copy of the weights as they are now.");

  py::class_<PyGeneratorTrainer>(m, "GeneratorTrainer",
                                 "Trains the MaskGIT generator on a tokenizer's codes of captioned clips, as `samor train-generator` does.")
      .def(py::init([](const std::optional<fs::path>& tokenizer, const py::object& config, const py::object& overrides, const std::string& data,
                       int zoo_clips, const std::vector<std::string>& bvh, const std::vector<std::string>& exclude,
                       const std::vector<std::string>& holdout_family, double validation_fraction, bool lenient, bool zoo_variation,
                       std::uint64_t seed, long long steps, const std::optional<fs::path>& text_table) {
             auto cfg = config_from<samor::model::GeneratorConfig>(config, overrides, "generator", "small", [](const std::string& t) {
               return samor::model::generator_config_from_json(t);
             });
             if (steps < 0) throw samor::error("samor.GeneratorTrainer: steps must be >= 0 (0: no planned length)");
             const auto s = clip_source(data, zoo_clips, bvh, exclude, holdout_family, validation_fraction, lenient, zoo_variation);
             py::gil_scoped_release nogil;
             return std::make_unique<PyGeneratorTrainer>(tokenizer.value_or(fs::path{}), cfg, s, seed, steps, text_table);
           }),
           py::arg("tokenizer") = py::none(), py::arg("config") = "small", py::arg("overrides") = py::none(), py::arg("data") = "zoo",
           py::arg("zoo_clips") = 2000, py::arg("bvh") = std::vector<std::string>{}, py::arg("exclude") = std::vector<std::string>{},
           py::arg("holdout_family") = std::vector<std::string>{}, py::arg("validation_fraction") = 0.05, py::arg("lenient") = false,
           py::arg("zoo_variation") = true, py::arg("seed") = 1, py::arg("steps") = 0, py::arg("text_table") = py::none(),
           "tokenizer: the tokenizer file, run directory or model folder whose codes it learns (None: the shipped one);\n"
           "the clips are encoded once, here. config: 'tiny', 'small' or a dict; overrides: fields to change.\n"
           "text_table: precomputed caption vectors (safetensors) instead of the built-in text encoder.")
      .def_property_readonly("config", [](PyGeneratorTrainer& t) { return json_to_python(samor::model::to_json(t.get().model().config())); })
      .def_property_readonly("tokenizer", [](const PyGeneratorTrainer& t) { return t.tokenizer().string(); }, "the tokenizer file it learns")
      .def_property_readonly("steps", [](PyGeneratorTrainer& t) { return t.get().steps(); }, "steps trained so far")
      .def_property_readonly("train_clips", [](PyGeneratorTrainer& t) { return t.get().data().train.size(); })
      .def_property_readonly("validation_clips", [](PyGeneratorTrainer& t) { return t.get().data().validation.size(); })
      .def(
          "step",
          [](PyGeneratorTrainer& t) {
            samor::model::GeneratorStepLog s;
            {
              py::gil_scoped_release nogil;
              s = t.get().step();
            }
            return generator_step_dict(s);
          },
          "One optimization step on a random batch; its losses and accuracies as a dict.")
      .def(
          "validate",
          [](PyGeneratorTrainer& t, std::size_t max_clips) {
            samor::model::GeneratorValidationLog v;
            {
              py::gil_scoped_release nogil;
              v = t.get().validate(max_clips);
            }
            return generator_validation_dict(v);
          },
          py::arg("max_clips") = 128, "Masked-token losses and accuracies on the held-out characters (fixed noise) as a dict.")
      .def(
          "fit",
          [](PyGeneratorTrainer& t, long long steps, const std::function<void(py::dict)>& progress, long long every, long long validate_every,
             const std::optional<fs::path>& checkpoint, long long checkpoint_every) {
            return fit_loop("samor.GeneratorTrainer", t.get(), steps, progress, every, validate_every, checkpoint, checkpoint_every,
                            generator_step_dict, [](const auto& v) { return generator_validation_dict(v); },
                            [&](const fs::path& p) { t.get().save(p, t.metadata()); });
          },
          py::arg("steps"), py::arg("progress") = nullptr, py::arg("every") = 10, py::arg("validate_every") = 0,
          py::arg("checkpoint") = py::none(), py::arg("checkpoint_every") = 0,
          "Trains until `steps` steps are done, as TokenizerTrainer.fit does (progress(dict) every `every` steps,\n"
          "validation every `validate_every` under 'validation', checkpoints). Returns the last step's dict.")
      .def(
          "save",
          [](PyGeneratorTrainer& t, const fs::path& p) {
            py::gil_scoped_release nogil;
            t.get().save(with_parent(p), t.metadata());
          },
          py::arg("path"), "A checkpoint that resume() continues from exactly; Generator.load reads it (with its tokenizer).")
      .def(
          "resume",
          [](PyGeneratorTrainer& t, const fs::path& p) {
            py::gil_scoped_release nogil;
            t.get().resume(p);
          },
          py::arg("path"), "Continues from a checkpoint of the same configuration and data.")
      .def(
          "export",
          [](PyGeneratorTrainer& t, const fs::path& p, const std::optional<std::string>& tokenizer_ref) {
            auto meta = t.metadata();
            if (tokenizer_ref) meta["generator.tokenizer"] = *tokenizer_ref;
            py::gil_scoped_release nogil;
            samor::model::save_generator(with_parent(p), t.get().model(), t.get().steps(), meta);
          },
          py::arg("path"), py::arg("tokenizer_ref") = py::none(),
          "The weights as a model ships; tokenizer_ref: how the file names its tokenizer (e.g. 'tokenizer.safetensors'\n"
          "beside it; default: the absolute path). Generator.load reads it.");

  // --- Pictures and pages --------------------------------------------------------------------
  m.def(
      "render_strip",
      [](const samor::Clip& clip, int frames, int width, int height) {
        samor::io::RenderOptions o;
        o.frames = frames;
        o.width = width;
        o.height = height;
        samor::io::Image img;
        {
          py::gil_scoped_release nogil;
          img = samor::render_strip(clip, o);
        }
        py::array_t<std::uint8_t> a({static_cast<py::ssize_t>(img.height), static_cast<py::ssize_t>(img.width), py::ssize_t{3}});
        std::memcpy(a.mutable_data(), img.rgb.data(), img.rgb.size());
        return a;
      },
      py::arg("clip"), py::arg("frames") = 8, py::arg("width") = 256, py::arg("height") = 256,
      "(height, frames * width, 3) uint8: a strip of evenly spaced frames (left limbs blue, right red).");
  m.def(
      "write_view",
      [](const fs::path& path, const std::vector<samor::Clip>& clips, const std::vector<std::string>& names, const std::string& title,
         bool overlay) {
        samor::io::ViewOptions o;
        o.title = title;
        o.overlay = overlay;
        py::gil_scoped_release nogil;
        samor::write_view(path, clips, o, names);
      },
      py::arg("path"), py::arg("clips"), py::arg("names") = std::vector<std::string>{}, py::arg("title") = "samor view",
      py::arg("overlay") = false,
      "A self-contained HTML page that plays the clips side by side (or overlaid) in the canonical frame.");

  // The types present themselves as samor.X (where users find them), not samor._samor.X.
  for (const char* name : {"Error", "ParseError", "IoError", "ShapeError", "Skeleton", "Clip", "Rig", "Tokens", "Tokenizer",
                           "EditResult", "Generator", "TokenizerTrainer", "GeneratorTrainer"})
    m.attr(name).attr("__module__") = "samor";
}
