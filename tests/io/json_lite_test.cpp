// json_lite: values, escapes, round trips, and garbage that must fail cleanly.

#include <gtest/gtest.h>

#include <random>

#include "core/io/json_lite.h"
#include "core/io/session.h"

namespace mapkeep::io {
namespace {

TEST(JsonLite, ParsesValuesAndKeepsRanges) {
  const std::string text = R"( {"a": [1, -2.5e3, true, false, null], "s": "x\"\u00e9\ud83d\ude00\n",
                              "o": {"k": {}} } )";
  auto v = json::Parse(text, "t");
  ASSERT_TRUE(v.ok()) << v.status().ToString();
  const json::Value* a = v->Find("a");
  ASSERT_NE(a, nullptr);
  ASSERT_EQ(a->items.size(), 5u);
  EXPECT_EQ(a->items[1].number, -2500.0);
  EXPECT_TRUE(a->items[2].boolean);
  EXPECT_TRUE(a->items[4].is_null());
  EXPECT_EQ(v->Find("s")->string, "x\"\xc3\xa9\xf0\x9f\x98\x80\n");
  const json::Value* o = v->Find("o");
  EXPECT_EQ(text.substr(o->begin, o->end - o->begin), "{\"k\": {}}");
  // Serialize -> parse gives the same document.
  auto again = json::Parse(json::Serialize(*v, 2), "t2");
  ASSERT_TRUE(again.ok());
  EXPECT_EQ(json::Serialize(*again), json::Serialize(*v));
  EXPECT_EQ(json::FormatNumber(3.0), "3");
  EXPECT_EQ(json::FormatNumber(0.1), "0.1");
}

TEST(JsonLite, GarbageFailsWithByteOffset) {
  const char* bad[] = {"", "{", "[1,]", "{\"a\" 1}", "{\"a\":}", "tru", "01", "1.", "-", "\"abc",
                       "\"\\x\"", "\"\\ud800\"", "[1] 2", "{1: 2}", "1e", "\"a\tb\"", "1e999"};
  for (const char* b : bad) {
    auto r = json::Parse(b, "g.json");
    ASSERT_FALSE(r.ok()) << b;
    EXPECT_NE(r.status().message().find("g.json: byte "), std::string::npos) << r.status().message();
  }
  std::string deep(100000, '[');
  auto r = json::Parse(deep, "deep.json");
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("nesting deeper than 64"), std::string::npos);
  // Random bytes never crash.
  std::mt19937 rng(5);
  const std::string alphabet = "{}[]\":,0123456789.eE+-truefalsn \\u\n";
  for (int k = 0; k < 2000; ++k) {
    std::string s(rng() % 40, ' ');
    for (char& c : s) c = alphabet[rng() % alphabet.size()];
    (void)json::Parse(s, "r");
  }
}

TEST(JsonLite, SessionJsonRejectsBadFields) {
  EXPECT_FALSE(ParseSessionJson("{\"robot\": 5}", "s.json").ok());
  EXPECT_FALSE(ParseSessionJson("{\"format\": \"other/1\"}", "s.json").ok());
  EXPECT_FALSE(ParseSessionJson("[]", "s.json").ok());
  auto nonrigid = ParseSessionJson(
      "{\"initial_guess\": {\"T_map_session\": [2,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1]}}", "s.json");
  ASSERT_FALSE(nonrigid.ok());
  EXPECT_NE(nonrigid.status().message().find("initial_guess"), std::string::npos);
  auto ok = ParseSessionJson("{\"format\": \"mapkeep-session/1\", \"robot\": \"r\"}", "s.json");
  ASSERT_TRUE(ok.ok());
  EXPECT_FALSE(ok->initial_guess.has_value());
}

}  // namespace
}  // namespace mapkeep::io
