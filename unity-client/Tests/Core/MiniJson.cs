// A small JSON reader for the tests (the fixtures' .json files): objects become
// SortedDictionary<string, object>, arrays List<object>, numbers double, and true, false,
// null and strings as themselves.
using System;
using System.Collections.Generic;
using System.Globalization;
using System.Text;

namespace Vrgps.Tests
{
    public static class MiniJson
    {
        public static object Parse(string text)
        {
            int i = 0;
            var v = Value(text, ref i);
            Skip(text, ref i);
            if (i != text.Length) throw new FormatException("text after the JSON value at " + i);
            return v;
        }

        static void Skip(string s, ref int i)
        {
            while (i < s.Length && char.IsWhiteSpace(s[i])) i++;
        }

        static object Value(string s, ref int i)
        {
            Skip(s, ref i);
            if (i >= s.Length) throw new FormatException("unexpected end");
            char c = s[i];
            if (c == '{')
            {
                var o = new SortedDictionary<string, object>(StringComparer.Ordinal);
                i++;
                Skip(s, ref i);
                if (s[i] == '}') { i++; return o; }
                while (true)
                {
                    Skip(s, ref i);
                    var key = Str(s, ref i);
                    Skip(s, ref i);
                    if (s[i++] != ':') throw new FormatException("expected : at " + i);
                    o[key] = Value(s, ref i);
                    Skip(s, ref i);
                    if (s[i] == ',') { i++; continue; }
                    if (s[i] == '}') { i++; return o; }
                    throw new FormatException("expected , or } at " + i);
                }
            }
            if (c == '[')
            {
                var a = new List<object>();
                i++;
                Skip(s, ref i);
                if (s[i] == ']') { i++; return a; }
                while (true)
                {
                    a.Add(Value(s, ref i));
                    Skip(s, ref i);
                    if (s[i] == ',') { i++; continue; }
                    if (s[i] == ']') { i++; return a; }
                    throw new FormatException("expected , or ] at " + i);
                }
            }
            if (c == '"') return Str(s, ref i);
            if (s.Substring(i).StartsWith("true")) { i += 4; return true; }
            if (s.Substring(i).StartsWith("false")) { i += 5; return false; }
            if (s.Substring(i).StartsWith("null")) { i += 4; return null; }
            int start = i;
            while (i < s.Length && "+-0123456789.eE".IndexOf(s[i]) >= 0) i++;
            var literal = s.Substring(start, i - start);
            long whole;
            // Integers stay exact (host_ns does not fit a double's 53 bits).
            if (literal.IndexOfAny(new[] { '.', 'e', 'E' }) < 0 && long.TryParse(literal, NumberStyles.Integer, CultureInfo.InvariantCulture, out whole))
                return whole;
            return double.Parse(literal, NumberStyles.Float, CultureInfo.InvariantCulture);
        }

        static string Str(string s, ref int i)
        {
            if (s[i] != '"') throw new FormatException("expected a string at " + i);
            i++;
            var b = new StringBuilder();
            while (s[i] != '"')
            {
                if (s[i] == '\\')
                {
                    i++;
                    char e = s[i++];
                    switch (e)
                    {
                        case 'n': b.Append('\n'); break;
                        case 't': b.Append('\t'); break;
                        case 'r': b.Append('\r'); break;
                        case 'b': b.Append('\b'); break;
                        case 'f': b.Append('\f'); break;
                        case 'u': b.Append((char)Convert.ToInt32(s.Substring(i, 4), 16)); i += 4; break;
                        default: b.Append(e); break;
                    }
                }
                else b.Append(s[i++]);
            }
            i++;
            return b.ToString();
        }

        /// <summary>Whether two parsed values are equal (numbers as doubles).</summary>
        public static bool Same(object a, object b, string path, List<string> diffs)
        {
            if (a == null || b == null)
            {
                if (a == b) return true;
                diffs.Add(path + ": " + Show(a) + " vs " + Show(b));
                return false;
            }
            var da = a as IDictionary<string, object>;
            var db = b as IDictionary<string, object>;
            if (da != null && db != null)
            {
                bool ok = true;
                foreach (var k in da.Keys)
                    if (!db.ContainsKey(k)) { diffs.Add(path + "." + k + " missing"); ok = false; }
                foreach (var k in db.Keys)
                    if (!da.ContainsKey(k)) { diffs.Add(path + "." + k + " unexpected"); ok = false; }
                    else ok &= Same(da[k], db[k], path + "." + k, diffs);
                return ok;
            }
            var la = a as List<object>;
            var lb = b as List<object>;
            if (la != null && lb != null)
            {
                if (la.Count != lb.Count) { diffs.Add(path + ": " + la.Count + " vs " + lb.Count + " items"); return false; }
                bool ok = true;
                for (int k = 0; k < la.Count; k++) ok &= Same(la[k], lb[k], path + "[" + k + "]", diffs);
                return ok;
            }
            if ((a is double || a is long) && (b is double || b is long))
            {
                if (a is long && b is long ? (long)a == (long)b : Convert.ToDouble(a) == Convert.ToDouble(b)) return true;
                diffs.Add(path + ": " + Show(a) + " vs " + Show(b));
                return false;
            }
            if (a.Equals(b)) return true;
            diffs.Add(path + ": " + Show(a) + " vs " + Show(b));
            return false;
        }

        static string Show(object o)
        {
            if (o == null) return "null";
            if (o is double) return ((double)o).ToString("R", CultureInfo.InvariantCulture);
            return o.ToString();
        }
    }
}
