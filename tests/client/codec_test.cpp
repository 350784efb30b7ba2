// Pure tests of the MQI codec, JSON decoding, Value printing and toplevel
// formatting (no sockets).
#include <gtest/gtest.h>

#include <cmath>

#include "scenekb/client/mqi_codec.h"
#include "scenekb/client/toplevel.h"
#include "scenekb/client/value.h"

namespace scenekb::client {
namespace {

TEST(FrameTest, EncodesUtf8ByteCount) {
  EXPECT_EQ(EncodeFrame("ü.\n"), "4.\nü.\n");
  EXPECT_EQ(EncodeFrame("close.\n"), "7.\nclose.\n");
}

TEST(FrameTest, CommandsWrapGoalAndDropFullStop) {
  EXPECT_EQ(RunCommand("on(X,Y). ", std::nullopt), "run((\non(X,Y)\n), _).\n");
  EXPECT_EQ(RunCommand("X = a % comment", 2.5), "run((\nX = a % comment\n), 2.5).\n");
  EXPECT_EQ(RunCommand("true", -3), "run((\ntrue\n), -1).\n");
  EXPECT_EQ(RunCommand("on(X,Y). % trailing comment", std::nullopt), "run((\non(X,Y)\n), _).\n");
  EXPECT_EQ(RunCommand("X = '.'", std::nullopt), "run((\nX = '.'\n), _).\n");
  EXPECT_EQ(RunCommand("X = 1.5.", std::nullopt), "run((\nX = 1.5\n), _).\n");
  EXPECT_EQ(RunAsyncCommand("p(X)", std::nullopt, false), "run_async((\np(X)\n), _, false).\n");
  EXPECT_EQ(AsyncResultCommand(std::nullopt), "async_result(-1).\n");
  EXPECT_EQ(AsyncResultCommand(0.5), "async_result(0.5).\n");
}

TEST(FrameTest, SplitFramesHeartbeatsAndSeveralInOneRead) {
  FrameDecoder d;
  d.Feed("..");
  auto r = d.Next();
  ASSERT_TRUE(r.ok());
  EXPECT_FALSE(r->has_value());
  d.Feed(".1");
  EXPECT_FALSE(d.Next()->has_value());
  d.Feed("0.\nabc");
  EXPECT_FALSE(d.Next()->has_value());
  d.Feed("defghij3.\nxyz");
  r = d.Next();
  ASSERT_TRUE(r.ok());
  ASSERT_TRUE(r->has_value());
  EXPECT_EQ(**r, "abcdefghij");
  r = d.Next();
  ASSERT_TRUE(r->has_value());
  EXPECT_EQ(**r, "xyz");
  EXPECT_EQ(d.heartbeats(), 3u);
  EXPECT_EQ(d.buffered(), 0u);
}

TEST(FrameTest, BadHeadersAreProtocolErrors) {
  for (const char* bad : {"x\n", "12x\n", "12.x", "99999999999999999999.\n"}) {
    FrameDecoder d;
    d.Feed(bad);
    auto r = d.Next();
    ASSERT_FALSE(r.ok()) << bad;
    EXPECT_EQ(r.status().code(), Status::Code::kProtocolError) << bad;
  }
  FrameDecoder small(10);
  small.Feed("11.\n");
  EXPECT_EQ(small.Next().status().code(), Status::Code::kProtocolError);
}

TEST(DecodeTest, TypedValues) {
  auto v = DecodeTermJson(
      R"({"functor":"f","args":["a", 1, 2.5, "Var", "_", [1, "b"], "12345678901234567890",
         "123", {"functor":"[|]","args":[1,"T"]}, "ü", true, -1.0Inf, 1.5NaN]})");
  ASSERT_TRUE(v.ok()) << v.status().ToString();
  ASSERT_TRUE(v->is_compound());
  EXPECT_EQ(v->functor(), "f");
  ASSERT_EQ(v->arity(), 13u);
  EXPECT_TRUE(v->arg(0).is_atom());
  EXPECT_EQ(v->arg(1), Value::Integer(1));
  EXPECT_TRUE(v->arg(2).is_float());
  EXPECT_DOUBLE_EQ(v->arg(2).float_value(), 2.5);
  EXPECT_TRUE(v->arg(3).is_variable());
  EXPECT_EQ(v->arg(4), Value());
  EXPECT_EQ(v->arg(5), Value::List({Value::Integer(1), Value::Atom("b")}));
  EXPECT_TRUE(v->arg(6).is_integer());
  EXPECT_FALSE(v->arg(6).fits_int64());
  EXPECT_EQ(v->arg(6).text(), "12345678901234567890");
  EXPECT_TRUE(v->arg(7).is_atom()) << "32-bit digit strings are atoms";
  EXPECT_EQ(v->arg(8).ToString(), "[1|T]");
  EXPECT_EQ(v->arg(9), Value::Atom("ü"));
  EXPECT_EQ(v->arg(10), Value::Atom("true"));
  EXPECT_TRUE(std::isinf(v->arg(11).float_value()));
  EXPECT_LT(v->arg(11).float_value(), 0);
  EXPECT_TRUE(std::isnan(v->arg(12).float_value()));
}

TEST(DecodeTest, BadJsonIsProtocolError) {
  EXPECT_EQ(DecodeTermJson("{\"functor\":").status().code(), Status::Code::kProtocolError);
  EXPECT_EQ(DecodeReply("\"maybe\"").status().code(), Status::Code::kProtocolError);
  EXPECT_EQ(DecodeReply(R"({"functor":"true","args":[["x"]]})").status().code(),
            Status::Code::kProtocolError);
}

TEST(DecodeTest, ReplyShapes) {
  auto t = DecodeReply(
      R"({"functor":"true","args":[[[{"functor":"=","args":["X","a"]},{"functor":"=","args":["Y",1]}],
                                    [{"functor":"=","args":["X","b"]},{"functor":"=","args":["Y",2]}]]]})");
  ASSERT_TRUE(t.ok());
  EXPECT_EQ(t->kind, Reply::Kind::kTrue);
  ASSERT_EQ(t->solutions.size(), 2u);
  EXPECT_EQ(t->solutions[1].at("X"), Value::Atom("b"));
  EXPECT_EQ(t->solutions[1].at("Y"), Value::Integer(2));
  EXPECT_EQ(DecodeReply("\"false\"")->kind, Reply::Kind::kFalse);
  auto e = DecodeReply(R"({"functor":"exception","args":["time_limit_exceeded"]})");
  ASSERT_TRUE(e.ok());
  EXPECT_EQ(e->kind, Reply::Kind::kException);
  EXPECT_EQ(ExceptionStatus(e->exception).code(), Status::Code::kQueryTimeLimit);
  EXPECT_EQ(ExceptionStatus(Value::Atom("cancel_goal")).code(), Status::Code::kCancelled);
  Status pe =
      ExceptionStatus(Value::Compound("type_error", {Value::Atom("integer"), Value::Atom("a")}));
  EXPECT_EQ(pe.code(), Status::Code::kPrologException);
  ASSERT_NE(pe.term(), nullptr);
  EXPECT_EQ(pe.term()->functor(), "type_error");
  EXPECT_EQ(pe.message(), "type_error(integer,a)");
}

TEST(ValueTest, ToStringIsPrologSyntax) {
  auto c = [](std::string f, std::vector<Value> a) {
    return Value::Compound(std::move(f), std::move(a));
  };
  auto a = [](std::string n) { return Value::Atom(std::move(n)); };
  auto i = [](int64_t n) { return Value::Integer(n); };
  EXPECT_EQ(a("hello world").ToString(), "'hello world'");
  EXPECT_EQ(a("don't").ToString(), "'don\\'t'");
  EXPECT_EQ(a("Abc").ToString(), "'Abc'");
  EXPECT_EQ(a("ü").ToString(), "ü");
  EXPECT_EQ(a("日本").ToString(), "'日本'");
  EXPECT_EQ(a("").ToString(), "''");
  EXPECT_EQ(a("[]").ToString(), "'[]'");
  EXPECT_EQ(a("\n").ToString(), "'\\n'");
  EXPECT_EQ(Value::List({}).ToString(), "[]");
  EXPECT_EQ(Value::String("a\"b").ToString(), "\"a\\\"b\"");
  EXPECT_EQ(Value::Float(1.0).ToString(), "1.0");
  EXPECT_EQ(Value::Float(1e20).ToString(), "1.0e+20");
  EXPECT_EQ(Value::Float(-0.5).ToString(), "-0.5");
  EXPECT_EQ(c("f", {a("a"), a("b")}).ToString(), "f(a,b)");
  EXPECT_EQ(c("f", {a("a"), a("b")}).ToToplevelString(), "f(a, b)");
  EXPECT_EQ(c(":-", {a("a"), c(",", {a("b"), a("c")})}).ToString(), "a:-b,c");
  EXPECT_EQ(c("-", {i(1), i(-1)}).ToString(), "1- -1");
  EXPECT_EQ(c("-", {i(1)}).ToString(), "- 1");
  EXPECT_EQ(c("-", {a("a")}).ToString(), "-a");
  EXPECT_EQ(c("-", {c("-", {i(1), i(2)}), i(3)}).ToString(), "1-2-3");
  EXPECT_EQ(c("-", {i(1), c("-", {i(2), i(3)})}).ToString(), "1-(2-3)");
  EXPECT_EQ(c("-", {c("+", {i(1), i(2)})}).ToString(), "- (1+2)");
  EXPECT_EQ(c("f", {c(",", {a("a"), a("b")})}).ToString(), "f((a,b))");
  EXPECT_EQ(c("is", {Value::Variable("X"), c("+", {i(1), i(2)})}).ToString(), "X is 1+2");
  EXPECT_EQ(c("{}", {c(",", {a("a"), a("b")})}).ToString(), "{a,b}");
  EXPECT_EQ(c("[|]", {a("a"), c("[|]", {a("b"), a("c")})}).ToString(), "[a,b|c]");
  EXPECT_EQ(c("f", {a(",")}).ToString(), "f(',')");
  EXPECT_EQ(c(";", {c("->", {a("a"), a("b")}), a("c")}).ToString(), "a->b;c");
  EXPECT_EQ(c("\\+", {a("a")}).ToString(), "\\+a");
  EXPECT_EQ(c(":", {a("p"), c(":", {a("q"), a("r")})}).ToString(), "p:q:r");
  EXPECT_EQ(c(":-", {a("a"), a("b")}).ToToplevelString(699), "(a:-b)");
  EXPECT_EQ(Value::BigInteger("-007")->ToString(), "-7");
  EXPECT_FALSE(Value::BigInteger("12a").has_value());
}

TEST(ValueTest, JsonRoundTrip) {
  Value v = Value::Compound(
      "on", {Value::Atom("cube_1"), Value::List({Value::Float(0.5), Value::Integer(3)})});
  auto back = DecodeTermJson(v.ToJson());
  ASSERT_TRUE(back.ok());
  EXPECT_EQ(*back, v);
}

TEST(ToplevelTest, FormatsLikeSwiToplevel) {
  EXPECT_EQ(FormatAnswers({}), "false.\n");
  EXPECT_EQ(FormatAnswers({Bindings()}), "true.\n");
  Bindings one({{"X", Value::Atom("a")}, {"Y", Value::Atom("b")}});
  Bindings two({{"X", Value::Atom("c")},
                {"Y", Value::Compound("f", {Value::Atom("d"), Value::Integer(1)})}});
  EXPECT_EQ(FormatAnswers({one, two}), "X = a,\nY = b ;\nX = c,\nY = f(d, 1).\n");
  // X = Y, Z = f(A), singleton W unbound.
  Bindings shared({{"X", Value::Variable("A")},
                   {"Y", Value::Variable("A")},
                   {"Z", Value::Compound("f", {Value::Variable("A"), Value::Variable("B")})},
                   {"W", Value()}});
  EXPECT_EQ(FormatSolution(shared), "X = Y,\nZ = f(X, _B)");
  EXPECT_EQ(FormatSolution(Bindings({{"X", Value()}})), "true");
  EXPECT_EQ(FormatSolution(
                Bindings({{"X", Value::Compound(":-", {Value::Atom("a"), Value::Atom("b")})}})),
            "X = (a:-b)");
  EXPECT_EQ(AnswersToJson({one}), R"({"result":"true","solutions":[{"X":"a","Y":"b"}]})");
  EXPECT_EQ(AnswersToJson({}), R"({"result":"false","solutions":[]})");
}

TEST(ToplevelTest, GoalVariableNames) {
  using V = std::vector<std::string>;
  EXPECT_EQ(GoalVariableNames("on(X, Y), color(X, _C), _"), (V{"X", "Y", "_C"}));
  EXPECT_EQ(GoalVariableNames("X = 'Y', Z = \"W\", Q = 0'A, R = `S`"), (V{"X", "Z", "Q", "R"}));
  EXPECT_EQ(GoalVariableNames("X = 1.5e10 % Comment Var\n, Y /* Z */ = f(Ab_1)"),
            (V{"X", "Y", "Ab_1"}));
  EXPECT_EQ(GoalVariableNames("atom_length(abc, N), N > 0x1F"), (V{"N"}));
  EXPECT_EQ(GoalVariableNames("true"), V{});
}

TEST(ToplevelTest, EndsWithFullStop) {
  EXPECT_TRUE(EndsWithFullStop("on(X, Y)."));
  EXPECT_TRUE(EndsWithFullStop("member(X,\n [a,b]).  \n"));
  EXPECT_TRUE(EndsWithFullStop("X = 1.5."));
  EXPECT_TRUE(EndsWithFullStop("X = 'a.'.% done"));
  EXPECT_FALSE(EndsWithFullStop("on(X, Y)"));
  EXPECT_FALSE(EndsWithFullStop("member(X,"));
  EXPECT_FALSE(EndsWithFullStop("X = 1.5"));
  EXPECT_FALSE(EndsWithFullStop("X = 'a."));     // open quote
  EXPECT_FALSE(EndsWithFullStop("X = \"a. b"));  // open string
  EXPECT_FALSE(EndsWithFullStop("T =.. L"));
  EXPECT_FALSE(EndsWithFullStop("X = a % comment."));
  EXPECT_FALSE(EndsWithFullStop("X = a /* open."));
  EXPECT_TRUE(EndsWithFullStop("X = a /* c. */ ."));
  EXPECT_TRUE(EndsWithFullStop("X = 0'. ."));
  EXPECT_FALSE(EndsWithFullStop(""));
}

}  // namespace
}  // namespace scenekb::client
