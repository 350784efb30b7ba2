// scenekbd: the scenekb daemon. Opens the KB (module scene, optional journal
// in --data-dir), starts the belief producer(s) and serves the KB over
// SWI-Prolog's MQI protocol (TCP and/or a Unix socket) until SIGINT/SIGTERM.
// Exit codes (as every scenekb tool): 0 stopped cleanly, 1 stopped on a
// runtime error, 2 usage or start-up error (bad option, missing file, port
// in use).
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>
#include <sys/stat.h>

#include <CLI/CLI.hpp>
#include <atomic>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <memory>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "belief_producer.h"
#include "facts_replay.h"
#include "live_frames.h"
#include "perception_producer.h"
#include "ros_glue.h"
#include "scenekb/perception/frames/frame_allocator.h"
#include "scenekb/prolog/knowledge_base.h"
#include "scenekb/prolog/runtime.h"
#include "scenekb/server/server.h"

namespace {

using scenekb::Result;
using scenekb::Status;

// Writes `text` to `path` atomically (write + rename), mode 0600.
Status WriteFileAtomically(const std::string& path, const std::string& text) {
  std::string tmp = path + ".tmp";
  {
    std::ofstream out(tmp, std::ios::trunc);
    if (!out) return Status::IoError("cannot write " + tmp);
    out << text;
    if (!out) return Status::IoError("cannot write " + tmp);
  }
  ::chmod(tmp.c_str(), 0600);
  if (std::rename(tmp.c_str(), path.c_str()) != 0) {
    return Status::IoError("cannot rename " + tmp + " to " + path);
  }
  return Status::Ok();
}

// A role's password: read from `path` if it exists, else generated and
// written there. Never logged.
Result<std::string> PasswordFromFile(const std::string& path) {
  struct stat st;
  if (::stat(path.c_str(), &st) == 0) return scenekb::server::ReadPasswordFile(path);
  std::string pw = scenekb::server::GeneratePassword();
  if (Status s = WriteFileAtomically(path, pw + "\n"); !s.ok()) return s;
  return pw;
}

// --history-keep: "N" steps, or N followed by s, m, h or d (seconds).
// Returns the amount and whether it is seconds.
scenekb::Result<std::pair<int64_t, bool>> ParseHistoryKeep(const std::string& text) {
  size_t used = 0;
  long long n = 0;
  try {
    n = std::stoll(text, &used);
  } catch (const std::exception&) {
    used = 0;
  }
  std::string unit = text.substr(used);
  static const std::pair<const char*, int64_t> kUnits[] = {
      {"", 0}, {"s", 1}, {"m", 60}, {"h", 3600}, {"d", 86400}};
  for (const auto& [u, secs] : kUnits) {
    if (used > 0 && n > 0 && unit == u) {
      return std::pair<int64_t, bool>(secs ? n * secs : n, secs != 0);
    }
  }
  return Status::InvalidArgument("--history-keep " + text +
                                 ": expected N steps or a duration like 30d, 12h, 90m, 3600s");
}

constexpr int kExitFailed = 1;  // stopped on a runtime error
constexpr int kExitError = 2;   // usage or start-up error

int Fail(const Status& s, int code = kExitError) {
  std::fprintf(stderr, "scenekbd: %s\n", s.ToString().c_str());
  return code;
}

// --models DIR: created only when unknown objects are learned into it (and
// then logged); with --no-learn a missing library is an error, not an empty
// folder made behind the user's back.
Status PrepareModelsDir(const std::string& dir, bool learn) {
  std::error_code ec;
  if (dir.empty() || std::filesystem::is_directory(dir, ec)) return Status::Ok();
  if (std::filesystem::exists(dir, ec)) {
    return Status::InvalidArgument("--models " + dir + ": not a directory");
  }
  if (!learn) {
    return Status::NotFound("--models " + dir +
                            ": no such directory (with --no-learn nothing would be learned into "
                            "it, so it is not created)");
  }
  if (!std::filesystem::create_directories(dir, ec) && ec) {
    return Status::IoError("--models " + dir + ": cannot create: " + ec.message());
  }
  spdlog::info("created the model library {} (empty: objects are learned into it as they are seen)",
               dir);
  return Status::Ok();
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"scenekbd: live symbolic world model served over SWI-Prolog's MQI"};
  scenekb::server::ServerOptions so;
  so.handle_signals = true;
  std::string port_file, password_file, write_password_file, admin_password_file;
  std::string facts_file, data_dir, log_level = "info";
  std::vector<std::string> rule_files;
  double rate_hz = 0;
  double stack_limit_mb = static_cast<double>(so.stack_limit_bytes >> 20);
  double max_answer_kb = static_cast<double>(so.max_answer_bytes >> 10);
  bool quiet = false, no_tcp = false;
  // Perception (--source): DESIGN.md data flow, one pipeline step per frame.
  scenekb::daemon::PerceptionOptions po;
  std::string scenario = "tabletop";
  double depth_scale = 0;

  app.add_option("--listen", so.listen,
                 "TCP address HOST:PORT (port 0 = any free port; without --listen, "
                 "127.0.0.1:$SCENEKB_PORT when that is set, as for the clients)")
      ->capture_default_str();
  app.add_flag("--no-tcp", no_tcp, "Do not listen on TCP (use with --unix)");
  app.add_option("--unix", so.unix_path, "Also listen on this Unix domain socket");
  app.add_option("--port-file", port_file, "Write the bound TCP port to this file");
  app.add_option("--password-file", password_file,
                 "Read-role password (generated and written there if the file is absent; "
                 "without this option a generated password is printed on stdout, labelled)");
  app.add_option("--write-password-file", write_password_file,
                 "Enable the write role with this password file");
  app.add_option("--admin-password-file", admin_password_file,
                 "Enable the unrestricted admin role with this password file");
  app.add_option("--http", so.http_listen,
                 "Live view in the browser on HOST:PORT (e.g. 127.0.0.1:8080; read-role "
                 "password; off unless given)");
  app.add_flag("--allow-quit", so.allow_quit, "Let a client's `quit` stop the daemon");
  app.add_option("--facts", facts_file, "Replay this facts file (step(Stamp, [Fact, ...]).)");
  app.add_option("--rate", rate_hz,
                 "Replay rate of --facts steps or --source frames per second (0 = as fast as possible)")
      ->capture_default_str();
  app.add_option("--rules", rule_files, "Load a rule file into module scene (repeatable)");
  // History store (prolog/src/history_store.h; README "History store").
  scenekb::prolog::KnowledgeBase::Options ko;
  std::string history_keep;
  app.add_option("--data-dir", data_dir,
                 "Keep the KB's history in DIR/scenekb.db (SQLite; an old DIR/scenekb.journal is "
                 "migrated once)");
  auto* history_opt = app.add_option(
      "--history", ko.history_location,
      "Keep the history in a PostgreSQL database shared by a fleet: postgresql://HOST[:PORT]/DB "
      "or a libpq conninfo (PG* variables fill in the rest); needs --robot");
  app.add_option("--robot", ko.robot, "This robot's name in a shared --history database")
      ->needs(history_opt);
  history_opt->excludes(app.get_option("--data-dir"));
  app.add_option("--fsync-every", ko.fsync_every_steps,
                 "fsync the history every N steps (the others survive a crash of the process, "
                 "not of the machine)")
      ->capture_default_str()
      ->check(CLI::PositiveNumber);
  app.add_option("--history-window", ko.history_window_steps,
                 "Steps of history kept in memory; older ones are read from the store "
                 "(0 = all in memory)")
      ->capture_default_str()
      ->check(CLI::NonNegativeNumber);
  app.add_option("--history-keep", history_keep,
                 "Forget history older than N steps, or a duration like 30d, 12h, 90m, 3600s "
                 "(default: keep everything)");
  app.add_flag("--recover-history,--recover-journal", ko.recover_corrupt_journal,
               "Move a damaged scenekb.db aside and start a new one, or keep the valid prefix of "
               "a damaged journal being migrated (default: refuse to start)");
  app.add_option("--query-timeout", so.query_timeout_s,
                 "Per-query time limit in seconds for the read/write roles (> 0)")
      ->capture_default_str()
      ->check(CLI::PositiveNumber);
  app.add_option("--max-connections", so.max_connections, "Maximum client connections")
      ->capture_default_str();
  app.add_option("--engines", so.engines, "Prolog engines shared by read/write queries")
      ->capture_default_str();
  app.add_option("--admin-engines", so.max_admin_engines,
                 "Maximum admin connections (each has its own engine)")
      ->capture_default_str();
  app.add_option("--stack-limit-mb", stack_limit_mb, "Stack limit of each engine (MB)")
      ->capture_default_str();
  app.add_option("--max-answer-kb", max_answer_kb, "Largest reply to one query (KB of JSON)")
      ->capture_default_str();
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error or off")
      ->capture_default_str();
  app.add_flag("--quiet", quiet, "Only log warnings and errors");
  bool no_answer_cache = false;
  app.add_flag("--no-answer-cache", no_answer_cache,
               "Run every query in Prolog (no reuse of a pure goal's reply until the next commit)");
  app.add_option("--source", po.source,
                 "Run perception on frames from tum:DIR | pcd:FILE_OR_DIR | pair:RGB,DEPTH[,XML] | "
                 "tiff:DIR | openni2[:DEVICE] | render:SCENE.json | ros | rosbag:FILE.bag "
                 "(ros: built with SCENEKB_ROS)");
  app.add_option("--models", po.pipeline.models_dir,
                 "Object model library directory (learned models are saved here; created when "
                 "missing unless --no-learn)");
  app.add_option("--scenario", scenario, "tabletop or ground (thresholds, on_table/on_ground)")
      ->check(CLI::IsMember({"tabletop", "ground"}))
      ->capture_default_str();
  app.add_option("--depth-scale", depth_scale,
                 "Depth image units per metre (default: from the data, TUM 5000, mm 1000)");
  app.add_flag("--loop", po.loop, "Replay the source again when it ends");
  app.add_option("--perception-nice", po.nice,
                 "Scheduling priority (nice) of the perception threads; below 0 keeps the frame "
                 "rate when clients keep the cores busy (needs CAP_SYS_NICE, else ignored)")
      ->capture_default_str();
  app.add_option("--perception-cpus", po.cpus,
                 "CPUs of the perception thread: auto (all but the first, leaving it to the "
                 "server, when there are two or more), all, or a list like 1,2-3")
      ->capture_default_str();
  app.add_option("--read-ahead", po.read_ahead, "Frames decoded ahead of the perception pipeline")
      ->capture_default_str()
      ->check(CLI::Range(1, 64));
  app.add_option("--still", po.still,
                 "Still captures: observe each frame again until its beliefs settle under "
                 "Formula 2 (auto = for a source of one frame, e.g. pcd:FILE)")
      ->check(CLI::IsMember({"auto", "on", "off"}))
      ->capture_default_str();
  app.add_flag("--sync-learning", po.sync_learning,
               "Reason about unknown objects and learn them inside the perception step, "
               "deterministically, also for a live source (replays always do)");
  app.add_option("--max-still-views", po.max_still_views, "Views of one still frame at most")
      ->capture_default_str()
      ->check(CLI::Range(1, 1000));
  scenekb::daemon::RosDaemonOptions ros_options;
  scenekb::daemon::AddRosOptions(app, &ros_options);
  bool once_flag = false, no_learn_flag = false;
  app.add_flag("--once", once_flag, "Process the source's frames once, then keep serving (the default)");
  app.add_flag("--no-learn", no_learn_flag, "Do not learn models of unknown objects");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : kExitError;  // CLI11's 105-109 are usage errors too
  }
  if (!facts_file.empty() && !po.source.empty()) {
    std::fprintf(stderr, "scenekbd: --facts and --source cannot be used together (both would "
                         "commit steps to the one KB)\n");
    return kExitError;
  }
  if (app.count("--listen") == 0) {
    if (const char* port = std::getenv("SCENEKB_PORT"); port != nullptr && *port != '\0') {
      so.listen = std::string("127.0.0.1:") + port;
    }
  }

  auto logger = spdlog::stderr_color_mt("scenekbd");
  spdlog::set_default_logger(logger);
  spdlog::set_level(quiet ? spdlog::level::warn : spdlog::level::from_str(log_level));
  if (no_tcp) so.listen.clear();
  so.answer_cache = !no_answer_cache;
  so.stack_limit_bytes = static_cast<size_t>(stack_limit_mb * 1024 * 1024);
  so.max_answer_bytes = static_cast<size_t>(max_answer_kb * 1024);

  // Passwords (never logged).
  bool print_password = password_file.empty();
  if (print_password) {
    so.read_password = scenekb::server::GeneratePassword();
  } else {
    auto pw = PasswordFromFile(password_file);
    if (!pw.ok()) return Fail(pw.status());
    so.read_password = pw.value();
  }
  if (!write_password_file.empty()) {
    auto pw = PasswordFromFile(write_password_file);
    if (!pw.ok()) return Fail(pw.status());
    so.write_password = pw.value();
  }
  if (!admin_password_file.empty()) {
    auto pw = PasswordFromFile(admin_password_file);
    if (!pw.ok()) return Fail(pw.status());
    so.admin_password = pw.value();
  }

  scenekb::prolog::Runtime::Options ro;
  ro.program_name = "scenekbd";
  ro.stack_limit_bytes = so.stack_limit_bytes;
  if (Status s = scenekb::prolog::Runtime::Initialize(ro); !s.ok()) return Fail(s);

  ko.rule_files = rule_files;
  ko.journal_dir = data_dir;
  if (!history_keep.empty()) {
    auto keep = ParseHistoryKeep(history_keep);
    if (!keep.ok()) return Fail(keep.status());
    if (keep.value().second) {
      ko.history_keep_seconds = static_cast<double>(keep.value().first);
    } else {
      ko.history_keep_steps = keep.value().first;
    }
  }
  auto kb = scenekb::prolog::KnowledgeBase::Open(ko);
  if (!kb.ok()) return Fail(kb.status());
  if (!kb.value()->journal_warning().empty()) {
    spdlog::warn("history: {}", kb.value()->journal_warning());
  }

  auto ros_glue = scenekb::daemon::RosGlue::Start(ros_options, po.source, kb.value().get());
  if (!ros_glue.ok()) return Fail(ros_glue.status());

  // ---- Belief producers -------------------------------------------------
  // Each producer commits whole belief states to the KB from its own thread.
  // Selected from the command line: the perception pipeline (--source,
  // perception_producer.cpp) and/or a facts replay (--facts).
  std::vector<std::unique_ptr<scenekb::daemon::BeliefProducer>> producers;
  // --http with --source: frames for the page, encoded off the perception
  // thread (live_frames.h); the server is bound once it exists.
  std::atomic<scenekb::server::Server*> live_server{nullptr};
  std::unique_ptr<scenekb::daemon::LiveFrames> live_frames;
  if (!so.http_listen.empty() && !po.source.empty()) {
    live_frames = std::make_unique<scenekb::daemon::LiveFrames>(
        [&live_server] {
          auto* s = live_server.load();
          return s != nullptr && s->LiveFrameWanted();
        },
        [&live_server](std::string message) {
          if (auto* s = live_server.load()) s->PublishLiveFrame(std::move(message));
        });
    po.live_frames = live_frames.get();
  }
  so.http_frames = live_frames != nullptr;
  so.http_source = !po.source.empty() ? po.source : facts_file.empty() ? "" : "facts:" + facts_file;
  if (!po.source.empty()) {
    // Per-frame buffers stay in the heap instead of fresh mmap'ed pages.
    (void)scenekb::perception::ConfigureAllocatorForFrames();
    std::string models_dir = po.pipeline.models_dir;
    po.pipeline = scenekb::perception::PipelineConfig::For(
        scenario == "ground" ? scenekb::perception::Scenario::kGround
                             : scenekb::perception::Scenario::kTabletop);
    po.pipeline.models_dir = models_dir;
    po.pipeline.learn_unknown = app.count("--no-learn") == 0;
    if (Status s = PrepareModelsDir(models_dir, po.pipeline.learn_unknown); !s.ok()) return Fail(s);
    if (depth_scale > 0) po.source_options.depth_scale = depth_scale;
    po.rate_hz = rate_hz;
    po.progress = !quiet;
    auto producer = scenekb::daemon::PerceptionProducer::Create(po);
    if (!producer.ok()) return Fail(producer.status());
    producers.push_back(std::move(producer).value());
  }
  if (!facts_file.empty()) {
    auto summary = scenekb::daemon::CheckFactsFile(facts_file);
    if (!summary.ok()) return Fail(summary.status());
    producers.push_back(std::make_unique<scenekb::daemon::FactsReplay>(
        facts_file, summary.value(), rate_hz, po.loop));
  }
  // -------------------------------------------------------------------------

  auto server = scenekb::server::Server::Create(so);
  if (!server.ok()) return Fail(server.status());
  std::unique_ptr<scenekb::server::Server> srv = std::move(server).value();
  live_server = srv.get();

  if (!port_file.empty() && srv->tcp_port() != 0) {
    if (Status s = WriteFileAtomically(port_file, std::to_string(srv->tcp_port()) + "\n");
        !s.ok()) {
      return Fail(s);
    }
  }
  if (print_password) {
    // Labelled, one per line (library(mqi)'s write_connection_values prints
    // them bare, for the client that launched it; nobody launches scenekbd so).
    if (srv->tcp_port() != 0) std::printf("port: %u\n", static_cast<unsigned>(srv->tcp_port()));
    std::printf(
        "password: %s   (read role; --password-file FILE keeps it in FILE, for "
        "clients' --password-file or SCENEKB_PASSWORD_FILE)\n",
        so.read_password.c_str());
    std::fflush(stdout);
  }
  spdlog::info("serving MQI on {}{}{}", so.listen.empty() ? "" : "127.0.0.1:",
               so.listen.empty() ? so.unix_path : std::to_string(srv->tcp_port()),
               so.unix_path.empty() || so.listen.empty() ? "" : " and " + so.unix_path);
  if (srv->http_port() != 0) {
    const std::string host = so.http_listen.substr(0, so.http_listen.rfind(':'));
    spdlog::info("live view on http://{}:{}/", host.empty() ? "127.0.0.1" : host, srv->http_port());
  }

  std::atomic<bool> stop{false};
  for (auto& p : producers) {
    if (Status s = p->Start(kb.value().get(), &stop); !s.ok()) {
      spdlog::error("{}: {}", p->name(), s.ToString());
    }
  }
  Status run = srv->Run();
  stop = true;
  if (ros_glue.value()) ros_glue.value()->Interrupt();
  for (auto& p : producers) p->Join();
  producers.clear();
  ros_glue.value().reset();  // after the sources: stops the ROS node
  live_frames.reset();  // its encoder publishes to the server
  live_server = nullptr;
  srv.reset();
  if (int stuck = scenekb::server::StuckEngines(); stuck > 0) {
    // A goal that blocks every signal still runs: do not wait for it (nor
    // run exit handlers under it); the journal is already on disk.
    spdlog::warn("stopped ({} engine(s) left running a goal that ignores signals)", stuck);
    spdlog::shutdown();
    std::fflush(nullptr);
    std::_Exit(run.ok() ? 0 : 1);
  }
  spdlog::info("stopped");
  return run.ok() ? 0 : Fail(run, kExitFailed);
}
