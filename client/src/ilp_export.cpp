// ILP export of recorded executions (ilp_export.h).
#include "scenekb/client/ilp_export.h"

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>
#include <sstream>

namespace scenekb::client {

namespace {

// One flattened background literal: name(episode, args...).
struct Literal {
  std::string name;
  std::vector<std::string> args;  // Prolog text of the atoms
  std::vector<bool> is_object;    // per arg
};

const std::set<std::string> kAttributes = {"type", "shape", "color", "material"};

bool AllAtoms(const Value& v) {
  for (const auto& a : v.args()) {
    if (!a.is_atom()) return false;
  }
  return true;
}

// Predicate names must be plain lower-case atoms for both tools.
bool PlainName(const std::string& s) {
  if (s.empty() || !(s[0] >= 'a' && s[0] <= 'z')) return false;
  for (char c : s) {
    if (!((c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '_'))
      return false;
  }
  return true;
}

std::vector<Literal> Flatten(const IlpEpisode& ep) {
  std::set<std::string> objects;
  for (const Value& f : ep.facts) {
    if (f.is_compound() && f.functor() == "object" && f.arity() == 1 && f.arg(0).is_atom()) {
      objects.insert(f.arg(0).text());
    }
  }
  std::vector<Literal> out;
  for (const Value& f : ep.facts) {
    if (f.is_atom() && PlainName(f.text())) {
      out.push_back({f.text(), {}, {}});
      continue;
    }
    if (!f.is_compound() || !AllAtoms(f) || !PlainName(f.functor())) continue;
    if (kAttributes.count(f.functor()) && f.arity() == 2) {
      const std::string& v = f.arg(1).text();
      if (v == "none" || !PlainName(v)) continue;
      out.push_back({v, {f.arg(0).ToString()}, {true}});
      continue;
    }
    Literal l{f.functor(), {}, {}};
    for (const auto& a : f.args()) {
      l.args.push_back(a.ToString());
      l.is_object.push_back(objects.count(a.text()) > 0);
    }
    out.push_back(std::move(l));
  }
  if (ep.action.is_compound() || ep.action.is_atom()) {
    Literal l{"act_" + ep.action.functor(), {}, {}};
    for (const auto& a : ep.action.args()) {
      l.args.push_back(a.ToString());
      l.is_object.push_back(a.is_atom() && objects.count(a.text()) > 0);
    }
    if (PlainName(l.name)) out.push_back(std::move(l));
  }
  return out;
}

std::string EpisodeId(size_t k) { return "e" + std::to_string(k + 1); }

struct Problem {
  // name/arity → sorted background lines (grouped per predicate)
  std::map<std::pair<std::string, size_t>, std::vector<std::string>> bk;
  // name/arity → arg types (object if it was an object in every fact)
  std::map<std::pair<std::string, size_t>, std::vector<bool>> types;
  std::vector<std::string> pos, neg;  // episode ids
  std::vector<std::string> comments;
};

Problem Build(const std::vector<IlpEpisode>& episodes) {
  Problem p;
  for (size_t k = 0; k < episodes.size(); ++k) {
    const IlpEpisode& ep = episodes[k];
    std::string e = EpisodeId(k);
    p.comments.push_back("% " + e + ": " + (ep.robot.empty() ? "" : "robot " + ep.robot + ": ") +
                         "executed(" + ep.action.ToString() + ", " + std::to_string(ep.step) +
                         ", " + (ep.failed ? "failure" : "success") + ")");
    (ep.failed ? p.pos : p.neg).push_back(e);
    for (const Literal& l : Flatten(ep)) {
      auto key = std::make_pair(l.name, l.args.size());
      std::string text = l.name + "(" + e;
      for (const auto& a : l.args) text += "," + a;
      text += ").";
      p.bk[key].push_back(text);
      auto it = p.types.find(key);
      if (it == p.types.end()) {
        p.types[key] = l.is_object;
      } else {
        for (size_t i = 0; i < l.is_object.size(); ++i) it->second[i] = it->second[i] && l.is_object[i];
      }
    }
  }
  for (auto& [key, lines] : p.bk) {
    std::sort(lines.begin(), lines.end());
    lines.erase(std::unique(lines.begin(), lines.end()), lines.end());
  }
  return p;
}

Status WriteFile(const std::filesystem::path& path, const std::string& text) {
  std::ofstream f(path, std::ios::trunc);
  f << text;
  f.close();
  if (!f) return Status::IoError("cannot write " + path.string());
  return Status::Ok();
}

std::string Header(const Problem& p, const std::string& what) {
  std::string s = "% scenekb export: " + what + "\n% episodes:\n";
  for (const auto& c : p.comments) s += c + "\n";
  return s + "\n";
}

}  // namespace

Result<std::vector<IlpEpisode>> FetchEpisodes(Connection& conn) {
  auto ex = conn.Query("executed(A, T, O)");
  if (!ex.ok()) return ex.status();
  std::vector<IlpEpisode> out;
  for (const Bindings& b : *ex) {
    IlpEpisode ep;
    ep.action = b.at("A");
    const Value& t = b.at("T");
    const Value& o = b.at("O");
    if (!t.is_integer() || !t.fits_int64() || !o.is_atom()) {
      return Status::ProtocolError("executed/3 gave a non-integer step or outcome: " +
                                   t.ToString() + ", " + o.ToString());
    }
    ep.step = t.integer();
    ep.failed = o.text() == "failure";
    auto st = conn.Query("state_at(" + std::to_string(ep.step) + ", Fs)");
    if (!st.ok()) return st.status();
    if (st->empty()) {
      return Status::InvalidArgument("state_at(" + std::to_string(ep.step) +
                                     ", _) failed for executed(" + ep.action.ToString() + ")");
    }
    const Value& fs = st->front().at("Fs");
    if (!fs.is_list()) return Status::ProtocolError("state_at/2 gave " + fs.ToString());
    ep.facts = fs.args();
    out.push_back(std::move(ep));
  }
  return out;
}

#ifndef SCENEKB_HAVE_POSTGRES
Result<std::vector<IlpEpisode>> FetchEpisodesFromHistory(const std::string& location,
                                                         const std::vector<std::string>&) {
  return Status::InvalidArgument("export --history " + location +
                                 ": this scenekb was built without PostgreSQL "
                                 "(cmake -DSCENEKB_POSTGRES=ON, libpq-dev)");
}
#endif

Status WriteIlpProblem(const std::vector<IlpEpisode>& episodes, IlpFormat format,
                       const std::string& out_dir) {
  if (episodes.empty()) {
    return Status::InvalidArgument("no recorded executions (executed/3) to export");
  }
  std::error_code ec;
  std::filesystem::create_directories(out_dir, ec);
  if (ec) return Status::IoError("cannot create " + out_dir + ": " + ec.message());
  const std::filesystem::path dir(out_dir);
  Problem p = Build(episodes);
  auto type_name = [](bool object) { return object ? "object" : "value"; };
  if (format == IlpFormat::kAleph) {
    std::ostringstream b;
    b << Header(p, "Aleph background (read_all(scene) with scene.f, scene.n)");
    b << ":- set(i, 3).\n:- set(clauses, 1).\n:- set(minpos, 1).\n:- set(noise, 0).\n\n";
    b << ":- modeh(1, fails(+episode)).\n";
    for (const auto& [key, types] : p.types) {
      b << ":- modeb(*, " << key.first << "(+episode";
      for (bool o : types) b << (o ? ",-" : ",#") << type_name(o);
      b << ")).\n";
    }
    b << "\n";
    for (const auto& [key, types] : p.types) {
      b << ":- determination(fails/1, " << key.first << "/" << key.second + 1 << ").\n";
    }
    b << "\n";
    for (const auto& [key, lines] : p.bk) {
      for (const auto& l : lines) b << l << "\n";
    }
    std::string f = "% positive examples: failed executions\n", n = "% negative examples: successful executions\n";
    for (const auto& e : p.pos) f += "fails(" + e + ").\n";
    for (const auto& e : p.neg) n += "fails(" + e + ").\n";
    if (Status s = WriteFile(dir / "scene.b", b.str()); !s.ok()) return s;
    if (Status s = WriteFile(dir / "scene.f", f); !s.ok()) return s;
    return WriteFile(dir / "scene.n", n);
  }
  std::ostringstream bk, bias, exs;
  bk << Header(p, "Popper background knowledge");
  for (const auto& [key, lines] : p.bk) {
    for (const auto& l : lines) bk << l << "\n";
  }
  exs << "% fails/1: failed executions are positive, successful ones negative\n";
  for (const auto& e : p.pos) exs << "pos(fails(" << e << ")).\n";
  for (const auto& e : p.neg) exs << "neg(fails(" << e << ")).\n";
  bias << "% Popper bias for fails/1 over scenekb execution contexts\n";
  bias << "max_vars(5).\nmax_body(4).\nmax_clauses(1).\n\n";
  bias << "head_pred(fails,1).\ntype(fails,(episode,)).\ndirection(fails,(in,)).\n\n";
  for (const auto& [key, types] : p.types) {
    bias << "body_pred(" << key.first << "," << key.second + 1 << ").\n";
    bias << "type(" << key.first << ",(episode,";
    for (size_t i = 0; i < types.size(); ++i) bias << (i ? "," : "") << type_name(types[i]);
    bias << (types.empty() ? ")).\n" : ")).\n");
    bias << "direction(" << key.first << ",(in,";
    for (size_t i = 0; i < types.size(); ++i) bias << (i ? "," : "") << "out";
    bias << ")).\n";
  }
  if (Status s = WriteFile(dir / "bk.pl", bk.str()); !s.ok()) return s;
  if (Status s = WriteFile(dir / "exs.pl", exs.str()); !s.ok()) return s;
  return WriteFile(dir / "bias.pl", bias.str());
}

}  // namespace scenekb::client
