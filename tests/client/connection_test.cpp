// The client against stock SWI-Prolog library(mqi) (the reference server)
// and against fake peers that misbehave.
#include "scenekb/client/connection.h"

#include <gtest/gtest.h>
#include <signal.h>

#include <chrono>
#include <cmath>
#include <thread>

#include "client/mqi_server.h"

namespace scenekb::client {
namespace {

using Code = Status::Code;
using scenekb::testing::FakeServer;
using scenekb::testing::MqiServer;

class StockMqiTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    server_ = new MqiServer();
    ASSERT_TRUE(server_->ok()) << server_->error();
  }
  static void TearDownTestSuite() {
    delete server_;
    server_ = nullptr;
  }
  std::unique_ptr<Connection> Connect() {
    ConnectOptions o;
    o.port = static_cast<uint16_t>(server_->port());
    o.password = server_->password();
    auto c = Connection::Connect(o);
    EXPECT_TRUE(c.ok()) << c.status().ToString();
    return c.ok() ? std::move(c).value() : nullptr;
  }
  static MqiServer* server_;
};
MqiServer* StockMqiTest::server_ = nullptr;

TEST_F(StockMqiTest, HandshakeReportsVersion) {
  auto c = Connect();
  ASSERT_NE(c, nullptr);
  EXPECT_EQ(c->protocol_major(), 1);
  EXPECT_FALSE(c->goal_thread().empty());
}

TEST_F(StockMqiTest, SeveralSolutions) {
  auto c = Connect();
  ASSERT_NE(c, nullptr);
  auto r = c->Query("member(X-Y, [a-1, b-2, c-3])");
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  ASSERT_EQ(r->size(), 3u);
  EXPECT_EQ((*r)[0].at("X"), Value::Atom("a"));
  EXPECT_EQ((*r)[2].at("X"), Value::Atom("c"));
  EXPECT_EQ((*r)[2].at("Y"), Value::Integer(3));
  // Several queries on one connection, and a goal with its own full stop.
  auto again = c->Query("X = 1 ; X = 2.");
  ASSERT_TRUE(again.ok());
  EXPECT_EQ(again->size(), 2u);
}

TEST_F(StockMqiTest, FalseAndTrue) {
  auto c = Connect();
  ASSERT_NE(c, nullptr);
  auto f = c->Query("fail");
  ASSERT_TRUE(f.ok());
  EXPECT_TRUE(f->empty());
  auto t = c->Query("true");
  ASSERT_TRUE(t.ok());
  ASSERT_EQ(t->size(), 1u);
  EXPECT_TRUE((*t)[0].empty());
}

TEST_F(StockMqiTest, ExceptionsCarryTheTerm) {
  auto c = Connect();
  ASSERT_NE(c, nullptr);
  auto r = c->Query("atom_length(a, b)");
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), Code::kPrologException);
  ASSERT_NE(r.status().term(), nullptr);
  EXPECT_EQ(r.status().term()->ToString(), "type_error(integer,b)");
  auto u = c->Query("atom_length(_, _)");
  ASSERT_FALSE(u.ok());
  EXPECT_EQ(u.status().term()->ToString(), "instantiation_error");
  auto e = c->Query("no_such_predicate_xyz");
  ASSERT_FALSE(e.ok());
  EXPECT_EQ(e.status().term()->functor(), "existence_error");
  // The connection stays usable.
  auto ok = c->Query("X = 1");
  ASSERT_TRUE(ok.ok());
  EXPECT_EQ((*ok)[0].at("X"), Value::Integer(1));
}

TEST_F(StockMqiTest, SyntaxErrorIsAnExceptionAndConnectionSurvives) {
  auto c = Connect();
  ASSERT_NE(c, nullptr);
  auto r = c->Query("foo(");
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), Code::kPrologException);
  ASSERT_NE(r.status().term(), nullptr);
  EXPECT_EQ(r.status().term()->functor(), "syntax_error");
  EXPECT_TRUE(c->Query("true").ok());
}

TEST_F(StockMqiTest, TypedValueDecoding) {
  auto c = Connect();
  ASSERT_NE(c, nullptr);
  auto r = c->Query(
      "X = f(g(h(1, [x])), [a, \"str\", 2.5, -7]), Y = 'hello world', U = 'ü', J = '日本語', "
      "B = 12345678901234567890, P = [1|_], C = {a, b}, F = -0.25, E = 1.0e10, L = [], N = "
      "-2147483649");
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  ASSERT_EQ(r->size(), 1u);
  const Bindings& b = (*r)[0];
  const Value& x = b.at("X");
  ASSERT_TRUE(x.is_compound());
  EXPECT_EQ(x.functor(), "f");
  EXPECT_EQ(x.arg(0).arg(0).arg(0), Value::Integer(1));
  EXPECT_EQ(x.arg(0).arg(0).arg(1), Value::List({Value::Atom("x")}));
  ASSERT_TRUE(x.arg(1).is_list());
  EXPECT_EQ(x.arg(1).arg(1).text(), "str");  // MQI sends strings as atoms
  EXPECT_DOUBLE_EQ(x.arg(1).arg(2).float_value(), 2.5);
  EXPECT_EQ(x.arg(1).arg(3), Value::Integer(-7));
  EXPECT_EQ(x.ToString(), "f(g(h(1,[x])),[a,str,2.5,-7])");
  EXPECT_EQ(b.at("Y").ToString(), "'hello world'");
  EXPECT_EQ(b.at("U"), Value::Atom("ü"));
  EXPECT_EQ(b.at("J"), Value::Atom("日本語"));
  EXPECT_TRUE(b.at("B").is_integer());
  EXPECT_EQ(b.at("B").text(), "12345678901234567890");
  EXPECT_EQ(b.at("P").functor(), "[|]");
  EXPECT_EQ(b.at("P").arg(0), Value::Integer(1));
  EXPECT_EQ(b.at("C").ToString(), "{a,b}");
  EXPECT_DOUBLE_EQ(b.at("F").float_value(), -0.25);
  EXPECT_TRUE(b.at("E").is_float());
  EXPECT_EQ(b.at("L"), Value::List({}));
  EXPECT_EQ(b.at("N"), Value::Integer(-2147483649LL));
}

TEST_F(StockMqiTest, UnicodeGoalText) {
  auto c = Connect();
  ASSERT_NE(c, nullptr);
  auto r = c->Query("atom_length('Grüße, 世界', N)");
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ((*r)[0].at("N"), Value::Integer(9));
}

TEST_F(StockMqiTest, QueryTimeLimit) {
  auto c = Connect();
  ASSERT_NE(c, nullptr);
  auto start = std::chrono::steady_clock::now();
  auto r = c->Query("sleep(5)", 0.3);
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), Code::kQueryTimeLimit);
  EXPECT_LT(std::chrono::steady_clock::now() - start, std::chrono::seconds(3));
  EXPECT_TRUE(c->Query("true").ok());
}

TEST_F(StockMqiTest, HeartbeatsKeepALongQueryAlive) {
  ConnectOptions o;
  o.port = static_cast<uint16_t>(server_->port());
  o.password = server_->password();
  // Longer than the 2 s heartbeat period (with slack for a loaded machine),
  // shorter than the query: only heartbeats can keep the call alive.
  o.reply_timeout = std::chrono::milliseconds(3500);
  auto c = Connection::Connect(o);
  ASSERT_TRUE(c.ok());
  auto r = (*c)->Query("sleep(4.5), X = done");
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ((*r)[0].at("X"), Value::Atom("done"));
  EXPECT_GE((*c)->last_heartbeats(), 2u);
}

TEST_F(StockMqiTest, AsyncOneAtATime) {
  auto c = Connect();
  ASSERT_NE(c, nullptr);
  ASSERT_TRUE(c->RunAsync("member(X, [1, 2])", false).ok());
  std::vector<int64_t> got;
  for (;;) {
    auto a = c->AsyncResult(5.0);
    ASSERT_TRUE(a.ok()) << a.status().ToString();
    if (a->kind == AsyncAnswer::Kind::kDone) break;
    ASSERT_EQ(a->kind, AsyncAnswer::Kind::kSolutions);
    ASSERT_EQ(a->solutions.size(), 1u);
    got.push_back(a->solutions[0].at("X").integer());
  }
  EXPECT_EQ(got, (std::vector<int64_t>{1, 2}));
  auto none = c->AsyncResult(0.1);
  ASSERT_FALSE(none.ok());
  EXPECT_EQ(none.status().code(), Code::kNoQuery);
}

TEST_F(StockMqiTest, AsyncFindAllAndFalse) {
  auto c = Connect();
  ASSERT_NE(c, nullptr);
  ASSERT_TRUE(c->RunAsync("member(X, [a, b, c])", true).ok());
  auto a = c->AsyncResult(5.0);
  ASSERT_TRUE(a.ok());
  EXPECT_EQ(a->solutions.size(), 3u);
  ASSERT_TRUE(c->RunAsync("fail", false).ok());
  auto f = c->AsyncResult(5.0);
  ASSERT_TRUE(f.ok());
  EXPECT_EQ(f->kind, AsyncAnswer::Kind::kFalse);
}

TEST_F(StockMqiTest, AsyncCancel) {
  auto c = Connect();
  ASSERT_NE(c, nullptr);
  ASSERT_TRUE(c->RunAsync("sleep(20)", false).ok());
  auto pending = c->AsyncResult(0.2);
  ASSERT_FALSE(pending.ok());
  EXPECT_EQ(pending.status().code(), Code::kResultNotAvailable);
  auto start = std::chrono::steady_clock::now();
  ASSERT_TRUE(c->CancelAsync().ok());
  auto cancelled = c->AsyncResult(5.0);
  ASSERT_FALSE(cancelled.ok());
  EXPECT_EQ(cancelled.status().code(), Code::kCancelled);
  EXPECT_LT(std::chrono::steady_clock::now() - start, std::chrono::seconds(3));
  // An endless generator: cancel and drain leave the connection idle.
  ASSERT_TRUE(c->RunAsync("between(1, inf, X), sleep(0.01)", false).ok());
  auto first = c->AsyncResult(5.0);
  ASSERT_TRUE(first.ok());
  EXPECT_EQ(first->solutions.at(0).at("X"), Value::Integer(1));
  EXPECT_TRUE(c->CancelAndDrain().ok());
  auto after = c->Query("X = ok");
  ASSERT_TRUE(after.ok());
  EXPECT_EQ((*after)[0].at("X"), Value::Atom("ok"));
  EXPECT_EQ(c->CancelAsync().code(), Code::kNoQuery);
}

TEST_F(StockMqiTest, AsyncExceptionAndTimeLimit) {
  auto c = Connect();
  ASSERT_NE(c, nullptr);
  ASSERT_TRUE(c->RunAsync("X is 1/0", false).ok());
  auto e = c->AsyncResult(5.0);
  ASSERT_FALSE(e.ok());
  EXPECT_EQ(e.status().code(), Code::kPrologException);
  EXPECT_EQ(e.status().term()->ToString(), "evaluation_error(zero_divisor)");
  ASSERT_TRUE(c->RunAsync("sleep(5)", false, 0.2).ok());
  auto t = c->AsyncResult(5.0);
  ASSERT_FALSE(t.ok());
  EXPECT_EQ(t.status().code(), Code::kQueryTimeLimit);
}

TEST_F(StockMqiTest, WrongPasswordIsAuthFailure) {
  ConnectOptions o;
  o.port = static_cast<uint16_t>(server_->port());
  o.password = "not-the-password";
  auto c = Connection::Connect(o);
  ASSERT_FALSE(c.ok());
  EXPECT_EQ(c.status().code(), Code::kAuthFailed) << c.status().ToString();
}

TEST_F(StockMqiTest, ShutdownFromAnotherThreadUnblocks) {
  auto c = Connect();
  ASSERT_NE(c, nullptr);
  std::thread t([&] {
    std::this_thread::sleep_for(std::chrono::milliseconds(200));
    c->Shutdown();
  });
  auto r = c->Query("sleep(10)");
  t.join();
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), Code::kConnectionClosed);
  EXPECT_FALSE(c->connected());
}

TEST(ConnectTest, RefusedIsAClearError) {
  ConnectOptions o;
  o.port = static_cast<uint16_t>(scenekb::testing::UnusedPort());
  auto c = Connection::Connect(o);
  ASSERT_FALSE(c.ok());
  EXPECT_EQ(c.status().code(), Code::kConnectionRefused);
  EXPECT_NE(c.status().message().find(std::to_string(o.port)), std::string::npos);
  ConnectOptions bad_host;
  bad_host.host = "no-such-host.invalid";
  auto h = Connection::Connect(bad_host);
  ASSERT_FALSE(h.ok());
  EXPECT_EQ(h.status().code(), Code::kUnreachable);
  ConnectOptions missing_unix;
  missing_unix.unix_socket = "/nonexistent/scenekb.sock";
  EXPECT_EQ(Connection::Connect(missing_unix).status().code(), Code::kConnectionRefused);
}

TEST(ConnectTest, UnixDomainSocket) {
  MqiServer::Options so;
  so.unix_socket = "/tmp/scenekb-client-test-" + std::to_string(::getpid()) + ".sock";
  MqiServer server(so);
  ASSERT_TRUE(server.ok()) << server.error();
  ConnectOptions o;
  o.unix_socket = so.unix_socket;
  o.password = server.password();
  std::unique_ptr<Connection> c;
  for (int i = 0; i < 50 && c == nullptr; ++i) {  // the socket appears asynchronously
    auto r = Connection::Connect(o);
    if (r.ok())
      c = std::move(r).value();
    else
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  ASSERT_NE(c, nullptr);
  auto r = c->Query("X = unix");
  ASSERT_TRUE(r.ok());
  EXPECT_EQ((*r)[0].at("X"), Value::Atom("unix"));
}

TEST(ConnectTest, ServerDiesMidQuery) {
  MqiServer server;
  ASSERT_TRUE(server.ok()) << server.error();
  ConnectOptions o;
  o.port = static_cast<uint16_t>(server.port());
  o.password = server.password();
  auto c = Connection::Connect(o);
  ASSERT_TRUE(c.ok());
  std::thread killer([&] {
    std::this_thread::sleep_for(std::chrono::milliseconds(300));
    ::kill(server.pid(), SIGKILL);
  });
  auto r = (*c)->Query("sleep(10)");
  killer.join();
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), Code::kConnectionClosed) << r.status().ToString();
  // Later calls fail cleanly too.
  EXPECT_EQ((*c)->Query("true").status().code(), Code::kConnectionClosed);
}

TEST(FakePeerTest, GarbageReplyIsProtocolError) {
  FakeServer fake([](int fd) {
    FakeServer::ReadFrame(fd);
    FakeServer::WriteFrame(fd, FakeServer::kHandshake);
    FakeServer::ReadFrame(fd);
    FakeServer::Write(fd, "HTTP/1.1 400 Bad Request\r\n\r\n");
    std::this_thread::sleep_for(std::chrono::milliseconds(200));
  });
  ConnectOptions o;
  o.port = static_cast<uint16_t>(fake.port());
  auto c = Connection::Connect(o);
  ASSERT_TRUE(c.ok()) << c.status().ToString();
  auto r = (*c)->Query("true");
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), Code::kProtocolError);
}

TEST(FakePeerTest, SilentServerTimesOut) {
  FakeServer fake([](int fd) {
    FakeServer::ReadFrame(fd);
    FakeServer::WriteFrame(fd, FakeServer::kHandshake);
    FakeServer::ReadFrame(fd);
    std::this_thread::sleep_for(std::chrono::milliseconds(1500));
  });
  ConnectOptions o;
  o.port = static_cast<uint16_t>(fake.port());
  o.reply_timeout = std::chrono::milliseconds(300);
  auto c = Connection::Connect(o);
  ASSERT_TRUE(c.ok());
  auto start = std::chrono::steady_clock::now();
  auto r = (*c)->Query("true");
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), Code::kTimeout);
  EXPECT_LT(std::chrono::steady_clock::now() - start, std::chrono::milliseconds(1200));
}

TEST(FakePeerTest, ClosedAfterPasswordIsAuthFailure) {
  FakeServer fake([](int fd) { FakeServer::ReadFrame(fd); });
  ConnectOptions o;
  o.port = static_cast<uint16_t>(fake.port());
  auto c = Connection::Connect(o);
  ASSERT_FALSE(c.ok());
  EXPECT_EQ(c.status().code(), Code::kAuthFailed);
}

TEST(FakePeerTest, WrongProtocolVersion) {
  FakeServer fake([](int fd) {
    FakeServer::ReadFrame(fd);
    FakeServer::WriteFrame(fd,
                           R"({"functor":"true","args":[[[{"functor":"version","args":[2,0]}]]]})");
    FakeServer::ReadFrame(fd);
  });
  ConnectOptions o;
  o.port = static_cast<uint16_t>(fake.port());
  auto c = Connection::Connect(o);
  ASSERT_FALSE(c.ok());
  EXPECT_EQ(c.status().code(), Code::kProtocolError);
}

}  // namespace
}  // namespace scenekb::client
